//! The HTTP layer's one error type and its mapping to status codes and the error body
//! `{"error": {"code", "message", "path"?, "kind"?}}` (docs/http.md, "Errors").
//!
//! User errors become 4xx with a message the user can act on; database and internal errors
//! become 500s whose details go to the log, not to the client. A corrupt grid is the exception:
//! its 500 says so (`corrupt_grid`), since the operator must act on it.

use axum::http::{header, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use serde::Serialize;

use crate::app::{AppError, SpecRejection};
use crate::spec::SpecError;
use crate::store::{JobStatus, StoreError};
use crate::wire::{ErrorCode, WireError};

#[derive(Debug)]
pub enum ApiError {
    /// A request-level error from the wire layer (filter, batch, simulate).
    Wire(WireError),
    /// A spec that does not validate: 422 `invalid_spec`, or 400 when it is not JSON at all.
    InvalidSpec(SpecError),
    /// 404 for an id or name that does not exist.
    NotFound(String),
    /// 404 for a path no route serves.
    NoRoute(String),
    /// 405 for a method a route does not serve.
    MethodNotAllowed(String),
    /// 409: the automaton's synthesis has not succeeded (yet).
    NotReady { id: String, status: Option<JobStatus>, error: Option<String> },
    /// 409 with a code: an operation that conflicts with the resource's state.
    Conflict { code: ErrorCode, message: String },
    /// 413: the body exceeds the configured limit.
    TooLarge { limit: usize },
    /// 415: the body is not declared as JSON.
    UnsupportedMediaType { found: Option<String> },
    /// 400 with a code and message: a query string or body that cannot be read.
    BadRequest { code: ErrorCode, message: String, path: Option<String> },
    /// 401: no API key, a malformed Authorization header or an unknown key (`service::auth`).
    Unauthorized(String),
    /// 403: a read-only key on a write route.
    Forbidden(String),
    /// 429: the job queue holds `limit` jobs; retry after `retry_after` seconds.
    TooManyJobs { limit: usize, retry_after: u64 },
    /// 503 while the server shuts down.
    ShuttingDown,
    /// A store error: a corrupt grid is reported, anything else is logged and hidden.
    Store(StoreError),
    /// A failure of ours: logged, reported as a generic 500.
    Internal(String),
}

impl From<StoreError> for ApiError {
    fn from(e: StoreError) -> Self {
        ApiError::Store(e)
    }
}

impl From<WireError> for ApiError {
    fn from(e: WireError) -> Self {
        ApiError::Wire(e)
    }
}

impl From<AppError> for ApiError {
    fn from(e: AppError) -> Self {
        match e {
            AppError::UnknownAutomaton { id, hint } => ApiError::NotFound(format!("there is no automaton {id}{hint}")),
            AppError::NoSynthesis { id } => ApiError::NotFound(format!("there is no automaton {id}")),
            AppError::NotReady { id, status, error } => ApiError::NotReady { id, status, error },
            AppError::Store(e) => ApiError::Store(e),
            AppError::Internal(m) => ApiError::Internal(m),
        }
    }
}

impl From<SpecRejection> for ApiError {
    fn from(e: SpecRejection) -> Self {
        match e {
            SpecRejection::NotJson(w) => ApiError::Wire(w),
            SpecRejection::Invalid(e) => ApiError::InvalidSpec(e),
        }
    }
}

#[derive(Serialize)]
struct ErrorBody {
    error: ErrorDetail,
}

#[derive(Serialize)]
struct ErrorDetail {
    code: ErrorCode,
    message: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    path: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    kind: Option<serde_json::Value>,
}

impl ApiError {
    /// The code, message, path and kind this error answers with; the status is the code's.
    fn parts(self) -> (ErrorCode, String, Option<String>, Option<serde_json::Value>) {
        use ApiError as E;
        use ErrorCode as C;
        match self {
            E::Wire(w) => (w.error_code(), w.message, w.path, None),
            E::InvalidSpec(e) => {
                let kind = serde_json::to_value(e.kind).ok();
                let malformed = e.kind == crate::spec::SpecErrorKind::MalformedJson;
                let code = if malformed { C::MalformedJson } else { C::InvalidSpec };
                (code, e.message, Some(e.path), kind)
            }
            E::NotFound(m) => (C::NotFound, m, None, None),
            E::NoRoute(m) => (C::NoRoute, m, None, None),
            E::MethodNotAllowed(m) => (C::MethodNotAllowed, m, None, None),
            E::NotReady { id, status, error } => {
                let message = match (status, error) {
                    (Some(JobStatus::Failed), Some(err)) => {
                        format!("the synthesis of automaton {id} failed ({err}); POST the spec again to retry")
                    }
                    (Some(JobStatus::Cancelled), _) => {
                        format!("the synthesis of automaton {id} was cancelled; POST the spec again to restart it")
                    }
                    (Some(s), _) => format!(
                        "the synthesis of automaton {id} has not succeeded yet (job {s}); poll GET /v1/automata/{id}"
                    ),
                    (None, _) => format!("automaton {id} has no synthesis job"),
                };
                (C::NotReady, message, None, None)
            }
            E::Conflict { code, message } => (code, message, None, None),
            E::TooLarge { limit } => (
                C::PayloadTooLarge,
                format!(
                    "the request body is larger than this server's limit of {limit} bytes ({}): send less (a batch \
                     can be split into several requests, answered in order), or start the server with a larger \
                     --max-body-bytes",
                    crate::human::human_bytes(limit as u128)
                ),
                None,
                None,
            ),
            E::UnsupportedMediaType { found } => (
                C::UnsupportedMediaType,
                match found {
                    Some(ct) => format!("the body must be JSON (Content-Type: application/json), not `{ct}`"),
                    None => "the body must be JSON: send the header Content-Type: application/json".into(),
                },
                None,
                None,
            ),
            E::BadRequest { code, message, path } => (code, message, path, None),
            E::Unauthorized(m) => (C::Unauthorized, m, None, None),
            E::Forbidden(m) => (C::Forbidden, m, None, None),
            E::TooManyJobs { limit, retry_after } => (
                C::TooManyJobs,
                format!(
                    "the job queue is full ({limit} jobs wait for a worker, this server's limit, --max-queued-jobs); \
                     the spec was not stored: POST it again in {retry_after} s"
                ),
                None,
                None,
            ),
            E::ShuttingDown => (C::ShuttingDown, "the server is shutting down; retry shortly".into(), None, None),
            E::Store(StoreError::CorruptGrid { automaton, grid, reason }) => {
                let message = format!(
                    "grid {grid} of automaton {automaton} is corrupt: {reason}; DELETE the automaton and POST its spec again"
                );
                tracing::error!(%automaton, %grid, %reason, "corrupt grid");
                (C::CorruptGrid, message, None, None)
            }
            E::Store(e @ StoreError::Full { .. }) => {
                tracing::error!(error = %e, "database full");
                (C::StorageFull, e.to_string(), None, None)
            }
            E::Store(e @ StoreError::Busy { .. }) => {
                tracing::warn!(error = %e, "database busy");
                (
                    C::StorageBusy,
                    "the database stayed locked by another writer past every retry; retry shortly".into(),
                    None,
                    None,
                )
            }
            E::Store(e) => {
                tracing::error!(error = %e, "store error");
                (C::Internal, "the server could not read or write its database; see its log".into(), None, None)
            }
            E::Internal(detail) => {
                tracing::error!(error = %detail, "internal error");
                (C::Internal, "internal error; see the server's log".into(), None, None)
            }
        }
    }
}

/// The HTTP status of an error code (`ErrorCode::http_status`).
pub fn status_of(code: ErrorCode) -> StatusCode {
    StatusCode::from_u16(code.http_status()).unwrap_or(StatusCode::INTERNAL_SERVER_ERROR)
}

/// Longest message sent, in bytes: messages quote what the client sent (a name, an id), and an
/// error must not echo a megabyte back.
pub const MAX_MESSAGE_BYTES: usize = 1024;

/// `message` with its middle left out if it is longer than `MAX_MESSAGE_BYTES`, keeping its start
/// (what is wrong) and its end (what to do).
pub fn clip_message(message: String) -> String {
    if message.len() <= MAX_MESSAGE_BYTES {
        return message;
    }
    let floor = |mut i: usize| {
        while !message.is_char_boundary(i) {
            i -= 1;
        }
        i
    };
    let head = floor(600);
    let tail = floor(message.len() - 300);
    let left_out = message[head..tail].chars().count();
    format!("{} ... ({left_out} characters left out) ... {}", &message[..head], &message[tail..])
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let extra = match &self {
            ApiError::Unauthorized(_) => Some((header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"))),
            ApiError::TooManyJobs { retry_after, .. } => Some((header::RETRY_AFTER, HeaderValue::from(*retry_after))),
            // The rest of the body was not read: the connection cannot carry another request, and
            // a client that is not told so reuses it and fails.
            ApiError::TooLarge { .. } => Some((header::CONNECTION, HeaderValue::from_static("close"))),
            _ => None,
        };
        let (code, message, path, kind) = self.parts();
        let message = clip_message(message);
        let body = ErrorBody { error: ErrorDetail { code, message, path, kind } };
        let bytes = serde_json::to_vec(&body).unwrap_or_else(|_| b"{\"error\":{\"code\":\"internal\"}}".to_vec());
        let mut resp = (status_of(code), bytes).into_response();
        resp.headers_mut().insert(header::CONTENT_TYPE, HeaderValue::from_static("application/json"));
        if let Some((name, value)) = extra {
            resp.headers_mut().insert(name, value);
        }
        resp
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn long_messages_lose_their_middle_at_character_boundaries() {
        let short = "there is no mode named `snow`".to_string();
        assert_eq!(clip_message(short.clone()), short);
        let long = format!("there is no mode named `{}`; modes are dry, ice", "é".repeat(5000));
        let clipped = clip_message(long);
        assert!(clipped.len() < MAX_MESSAGE_BYTES + 64, "{}", clipped.len());
        assert!(clipped.starts_with("there is no mode named `é"), "{clipped}");
        assert!(clipped.ends_with("; modes are dry, ice"), "{clipped}");
        assert!(clipped.contains("characters left out"), "{clipped}");
    }
}
