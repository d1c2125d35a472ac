//! The machine-readable codes of the API's errors (`{"error": {"code": ...}}`), each with the HTTP
//! status it is answered with. The wire layer, the HTTP layer and the command line name errors by
//! these codes; the status of every code is written here and nowhere else.
//!
//! A failed job is not an HTTP error (the request that reads it succeeds); its `error` starts with
//! a `JobErrorCode` instead.
//!
//! Owns: the list of codes, their names on the wire and their statuses. It must not build messages
//! or responses: `wire::WireError` and `service::errors` do.

use serde::{Serialize, Serializer};

/// An error code of the API. The names on the wire are snake_case (`malformed_json`); one name,
/// `invalid_query`, is answered with two statuses (400 for a query string that cannot be read or a
/// listing parameter out of range, 422 for a figure parameter), so it has two variants.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ErrorCode {
    /// 400: the body (or a spec) is not JSON at all.
    MalformedJson,
    /// 422: a spec that does not validate (its `kind` says why).
    InvalidSpec,
    /// 422: JSON of the wrong shape, or a value out of range, in a filter or simulate request.
    InvalidRequest,
    /// 422: an expression of a simulate request (`nominal`, `stop`) that does not compile.
    InvalidExpression,
    /// 422: a mode name the automaton does not have.
    UnknownMode,
    /// 422: a list of the wrong length.
    WrongDimension,
    /// 422: a number that is NaN, infinite or too large to represent.
    NonFinite,
    /// 422: a state outside the grid's box.
    OutsideGrid,
    /// 422: the global CBF was asked for and the automaton has none.
    NoGlobalCbf,
    /// 422: more next modes than the filter QP takes constraints.
    TooManyConstraints,
    /// 413: more queries in one batch than the server allows.
    BatchTooLarge,
    /// 500: the filter QP could not be solved.
    SolverFailed,
    /// 400: a query string that cannot be read, or a listing parameter out of range.
    InvalidQuery,
    /// 422: a figure parameter (`plot.svg`, `simulate?format=svg`) that does not fit the automaton;
    /// on the wire `invalid_query`, as `InvalidQuery`.
    InvalidFigureQuery,
    /// 400: a URL path that cannot be read.
    InvalidPath,
    /// 400: a request body that cannot be read.
    UnreadableBody,
    /// 401: no API key, a malformed Authorization header, or an unknown key.
    Unauthorized,
    /// 403: a read-only key on a write route.
    Forbidden,
    /// 404: an id or a name that does not exist.
    NotFound,
    /// 404: a path no route serves.
    NoRoute,
    /// 405: a method the route does not serve.
    MethodNotAllowed,
    /// 409: the automaton's synthesis has not succeeded (yet).
    NotReady,
    /// 409: a job that has finished already cannot be cancelled.
    AlreadyFinished,
    /// 413: a body beyond the server's limit.
    PayloadTooLarge,
    /// 415: a body not declared as JSON.
    UnsupportedMediaType,
    /// 429: the job queue is full; the spec was not stored.
    TooManyJobs,
    /// 500: a stored grid that fails its checksum (the operator must act).
    CorruptGrid,
    /// 500: anything else that went wrong on the server (details in its log).
    Internal,
    /// 503: the server is shutting down.
    ShuttingDown,
    /// 503: the database stayed locked by another writer past every retry.
    StorageBusy,
    /// 507: the disk, or the configured size cap, has no room.
    StorageFull,
}

impl ErrorCode {
    /// Every code, in the order above.
    pub const ALL: [ErrorCode; 31] = [
        ErrorCode::MalformedJson,
        ErrorCode::InvalidSpec,
        ErrorCode::InvalidRequest,
        ErrorCode::InvalidExpression,
        ErrorCode::UnknownMode,
        ErrorCode::WrongDimension,
        ErrorCode::NonFinite,
        ErrorCode::OutsideGrid,
        ErrorCode::NoGlobalCbf,
        ErrorCode::TooManyConstraints,
        ErrorCode::BatchTooLarge,
        ErrorCode::SolverFailed,
        ErrorCode::InvalidQuery,
        ErrorCode::InvalidFigureQuery,
        ErrorCode::InvalidPath,
        ErrorCode::UnreadableBody,
        ErrorCode::Unauthorized,
        ErrorCode::Forbidden,
        ErrorCode::NotFound,
        ErrorCode::NoRoute,
        ErrorCode::MethodNotAllowed,
        ErrorCode::NotReady,
        ErrorCode::AlreadyFinished,
        ErrorCode::PayloadTooLarge,
        ErrorCode::UnsupportedMediaType,
        ErrorCode::TooManyJobs,
        ErrorCode::CorruptGrid,
        ErrorCode::Internal,
        ErrorCode::ShuttingDown,
        ErrorCode::StorageBusy,
        ErrorCode::StorageFull,
    ];

    /// The code as the error body carries it.
    pub fn as_str(self) -> &'static str {
        use ErrorCode as C;
        match self {
            C::MalformedJson => "malformed_json",
            C::InvalidSpec => "invalid_spec",
            C::InvalidRequest => "invalid_request",
            C::InvalidExpression => "invalid_expression",
            C::UnknownMode => "unknown_mode",
            C::WrongDimension => "wrong_dimension",
            C::NonFinite => "non_finite",
            C::OutsideGrid => "outside_grid",
            C::NoGlobalCbf => "no_global_cbf",
            C::TooManyConstraints => "too_many_constraints",
            C::BatchTooLarge => "batch_too_large",
            C::SolverFailed => "solver_failed",
            C::InvalidQuery | C::InvalidFigureQuery => "invalid_query",
            C::InvalidPath => "invalid_path",
            C::UnreadableBody => "unreadable_body",
            C::Unauthorized => "unauthorized",
            C::Forbidden => "forbidden",
            C::NotFound => "not_found",
            C::NoRoute => "no_route",
            C::MethodNotAllowed => "method_not_allowed",
            C::NotReady => "not_ready",
            C::AlreadyFinished => "already_finished",
            C::PayloadTooLarge => "payload_too_large",
            C::UnsupportedMediaType => "unsupported_media_type",
            C::TooManyJobs => "too_many_jobs",
            C::CorruptGrid => "corrupt_grid",
            C::Internal => "internal",
            C::ShuttingDown => "shutting_down",
            C::StorageBusy => "storage_busy",
            C::StorageFull => "storage_full",
        }
    }

    /// The HTTP status an error with this code is answered with.
    pub fn http_status(self) -> u16 {
        use ErrorCode as C;
        match self {
            C::MalformedJson | C::InvalidQuery | C::InvalidPath | C::UnreadableBody => 400,
            C::Unauthorized => 401,
            C::Forbidden => 403,
            C::NotFound | C::NoRoute => 404,
            C::MethodNotAllowed => 405,
            C::NotReady | C::AlreadyFinished => 409,
            C::PayloadTooLarge | C::BatchTooLarge => 413,
            C::UnsupportedMediaType => 415,
            C::InvalidSpec
            | C::InvalidRequest
            | C::InvalidExpression
            | C::UnknownMode
            | C::WrongDimension
            | C::NonFinite
            | C::OutsideGrid
            | C::NoGlobalCbf
            | C::TooManyConstraints
            | C::InvalidFigureQuery => 422,
            C::TooManyJobs => 429,
            C::SolverFailed | C::CorruptGrid | C::Internal => 500,
            C::ShuttingDown | C::StorageBusy => 503,
            C::StorageFull => 507,
        }
    }
}

/// The code that starts the `error` of a failed job (`time_limit: the synthesis ran longer ...`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum JobErrorCode {
    /// The job ran longer than the server's `--max-job-secs`.
    TimeLimit,
    /// The result could not be stored: the disk, or the size cap, has no room.
    StorageFull,
    /// The result could not be stored: the database file could not be written.
    StorageIo,
    /// The database stayed locked by another writer past every retry.
    StorageBusy,
}

impl JobErrorCode {
    /// The code as the job's `error` starts with it.
    pub fn as_str(self) -> &'static str {
        match self {
            JobErrorCode::TimeLimit => "time_limit",
            JobErrorCode::StorageFull => "storage_full",
            JobErrorCode::StorageIo => "storage_io",
            JobErrorCode::StorageBusy => "storage_busy",
        }
    }
}

impl std::fmt::Display for JobErrorCode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::fmt::Display for ErrorCode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl Serialize for ErrorCode {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.as_str())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_code_has_a_snake_case_name_and_an_error_status() {
        for code in ErrorCode::ALL {
            let name = code.as_str();
            assert!(!name.is_empty() && name.bytes().all(|b| b.is_ascii_lowercase() || b == b'_'), "{name}");
            assert!((400..600).contains(&code.http_status()), "{name}: {}", code.http_status());
            assert_eq!(serde_json::to_value(code).unwrap(), name);
        }
        let mut names: Vec<(&str, u16)> = ErrorCode::ALL.iter().map(|c| (c.as_str(), c.http_status())).collect();
        names.sort();
        names.dedup();
        assert_eq!(names.len(), ErrorCode::ALL.len(), "two variants share a name and a status");
        assert_eq!(ErrorCode::InvalidQuery.as_str(), ErrorCode::InvalidFigureQuery.as_str());
        assert_eq!((ErrorCode::InvalidQuery.http_status(), ErrorCode::InvalidFigureQuery.http_status()), (400, 422));
        assert_eq!(ErrorCode::StorageFull.http_status(), 507);
        assert_eq!(ErrorCode::BatchTooLarge.http_status(), 413);
        assert_eq!(ErrorCode::StorageFull.as_str(), JobErrorCode::StorageFull.as_str());
        assert_eq!(ErrorCode::StorageBusy.as_str(), JobErrorCode::StorageBusy.as_str());
        assert_eq!(JobErrorCode::TimeLimit.to_string(), "time_limit");
        assert_eq!(JobErrorCode::StorageIo.to_string(), "storage_io");
    }
}
