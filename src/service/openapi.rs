//! The OpenAPI document of the service, `api/openapi.json`, embedded at build time and served
//! verbatim at `GET /openapi.json` (a test checks it describes every route of `ROUTES`).

/// The document, byte for byte as in `api/openapi.json`.
pub const DOCUMENT: &str = include_str!("../../api/openapi.json");
