//! The path and query extractors of the routes: axum's own, with their rejections answered in the
//! API's error shape (`{"error": {"code", "message"}}`, 400 `invalid_path` / `invalid_query`)
//! rather than as plain text.
//!
//! Owns only that mapping; it must not validate values (the handlers do, naming the parameter).

use axum::extract::rejection::{PathRejection, QueryRejection};
use axum::extract::FromRequestParts;
use axum::http::request::Parts;
use serde::de::DeserializeOwned;

use super::errors::ApiError;
use crate::wire::ErrorCode;

/// `axum::extract::Path`, rejecting with 400 `invalid_path` (e.g. a segment that is not UTF-8
/// once percent-decoded).
pub struct Path<T>(pub T);

impl<T, S> FromRequestParts<S> for Path<T>
where
    T: DeserializeOwned + Send,
    S: Send + Sync,
{
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &S) -> Result<Self, ApiError> {
        match axum::extract::Path::<T>::from_request_parts(parts, state).await {
            Ok(axum::extract::Path(v)) => Ok(Path(v)),
            Err(rej) => Err(path_rejection(&rej)),
        }
    }
}

fn path_rejection(rej: &PathRejection) -> ApiError {
    ApiError::BadRequest {
        code: ErrorCode::InvalidPath,
        message: format!("the URL path cannot be read: {}", rej.body_text()),
        path: None,
    }
}

/// `axum::extract::Query`, rejecting with 400 `invalid_query` (e.g. a parameter given twice).
pub struct Query<T>(pub T);

impl<T, S> FromRequestParts<S> for Query<T>
where
    T: DeserializeOwned,
    S: Send + Sync,
{
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &S) -> Result<Self, ApiError> {
        match axum::extract::Query::<T>::from_request_parts(parts, state).await {
            Ok(axum::extract::Query(v)) => Ok(Query(v)),
            Err(rej) => Err(query_rejection(&rej)),
        }
    }
}

fn query_rejection(rej: &QueryRejection) -> ApiError {
    ApiError::BadRequest {
        code: ErrorCode::InvalidQuery,
        message: format!("the query string cannot be read: {}", rej.body_text()),
        path: None,
    }
}
