//! Optional access control by API keys: `Authorization: Bearer KEY`, read-only or read-write.
//!
//! Owns: the key set (`ApiKeys`, parsed from `ro:KEY` / `rw:KEY` entries given as flags, an
//! environment variable or a file), the rule of which request needs which access (`required`),
//! and the middleware that enforces it (`require_key`). Keys are held only as SHA-256 digests and
//! compared in constant time: every configured digest is compared with `subtle`'s `ConstantTimeEq`
//! and the results are combined without an early exit, so the time taken does not depend on which
//! key matched or how much of one did.
//! It must not log, print or echo a key: errors name the file and line, never the text on it, and
//! `Debug` shows only how many keys there are.

use std::fmt;
use std::path::Path;
use std::sync::Arc;

use axum::extract::{Request, State};
use axum::http::{header, Method};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use sha2::{Digest, Sha256};
use subtle::{Choice, ConstantTimeEq};
use thiserror::Error;

use super::errors::ApiError;
use super::AppState;

/// Shortest key accepted.
pub const MIN_KEY_LEN: usize = 16;

/// What a key may do.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Access {
    /// GET routes and the read-only POSTs: filter, filter/batch, simulate.
    ReadOnly,
    /// Everything.
    ReadWrite,
}

#[derive(Clone)]
struct StoredKey {
    digest: [u8; 32],
    access: Access,
}

/// The configured keys; empty means access control is off.
#[derive(Clone, Default)]
pub struct ApiKeys {
    keys: Arc<Vec<StoredKey>>,
}

impl fmt::Debug for ApiKeys {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let (ro, rw) = self.counts();
        write!(f, "ApiKeys {{ read_only: {ro}, read_write: {rw} }}")
    }
}

/// Why the key configuration was refused. No variant carries the key or the line's text.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum KeyError {
    #[error("{at}: expected `ro:KEY` or `rw:KEY` (a key is read-only `ro` or read-write `rw`)")]
    NoAccess { at: String },
    #[error("{at}: the key is empty")]
    Empty { at: String },
    #[error("{at}: the key has {len} characters; a key needs at least {MIN_KEY_LEN}")]
    TooShort { at: String, len: usize },
    #[error(
        "{at}: the key holds a character that cannot stand in a Bearer token; use letters, digits and \
         - . _ ~ + / (and = at the end)"
    )]
    BadCharacter { at: String },
    #[error("cannot read the API key file {file}: {reason}")]
    Unreadable { file: String, reason: String },
    #[error("the API key file {file} holds no keys (only comments or blank lines)")]
    NoKeysInFile { file: String },
}

/// A key may use the characters of RFC 6750's `b64token`, so it can stand in the header as is.
fn valid_token(key: &str) -> bool {
    let body = key.trim_end_matches('=');
    !body.is_empty()
        && body.bytes().all(|b| b.is_ascii_alphanumeric() || matches!(b, b'-' | b'.' | b'_' | b'~' | b'+' | b'/'))
}

/// Parses one `ro:KEY` or `rw:KEY`; `at` says where it came from in errors.
fn parse_entry(entry: &str, at: &str) -> Result<StoredKey, KeyError> {
    let entry = entry.trim();
    let (access, key) = match entry.split_once(':') {
        Some(("ro", key)) => (Access::ReadOnly, key),
        Some(("rw", key)) => (Access::ReadWrite, key),
        _ => return Err(KeyError::NoAccess { at: at.to_string() }),
    };
    if key.is_empty() {
        return Err(KeyError::Empty { at: at.to_string() });
    }
    if !valid_token(key) {
        return Err(KeyError::BadCharacter { at: at.to_string() });
    }
    let len = key.chars().count();
    if len < MIN_KEY_LEN {
        return Err(KeyError::TooShort { at: at.to_string(), len });
    }
    Ok(StoredKey { digest: Sha256::digest(key.as_bytes()).into(), access })
}

impl ApiKeys {
    /// The keys of `entries` (each `ro:KEY` or `rw:KEY`, from flags or the environment; `source`
    /// names them in errors) and of the file, if given.
    pub fn load(entries: &[String], source: &str, file: Option<&Path>) -> Result<ApiKeys, KeyError> {
        let mut keys = Vec::new();
        for (i, e) in entries.iter().enumerate() {
            keys.push(parse_entry(e, &format!("{source} entry {}", i + 1))?);
        }
        if let Some(path) = file {
            let shown = path.display().to_string();
            let text = std::fs::read_to_string(path)
                .map_err(|e| KeyError::Unreadable { file: shown.clone(), reason: e.to_string() })?;
            let before = keys.len();
            for (i, line) in text.lines().enumerate() {
                let line = line.trim();
                if line.is_empty() || line.starts_with('#') {
                    continue;
                }
                keys.push(parse_entry(line, &format!("{shown} line {}", i + 1))?);
            }
            if keys.len() == before {
                return Err(KeyError::NoKeysInFile { file: shown });
            }
        }
        Ok(ApiKeys { keys: Arc::new(keys) })
    }

    /// True when at least one key is configured (access control is on).
    pub fn enabled(&self) -> bool {
        !self.keys.is_empty()
    }

    /// How many read-only and read-write keys there are.
    pub fn counts(&self) -> (usize, usize) {
        let ro = self.keys.iter().filter(|k| k.access == Access::ReadOnly).count();
        (ro, self.keys.len() - ro)
    }

    /// The access `presented` grants, if it is a configured key. Every configured key is compared,
    /// in constant time, whatever matches.
    pub fn check(&self, presented: &[u8]) -> Option<Access> {
        let digest: [u8; 32] = Sha256::digest(presented).into();
        let mut found = Choice::from(0);
        let mut write = Choice::from(0);
        for k in self.keys.iter() {
            let eq = digest.ct_eq(&k.digest);
            found |= eq;
            write |= eq & Choice::from((k.access == Access::ReadWrite) as u8);
        }
        match (bool::from(found), bool::from(write)) {
            (false, _) => None,
            (true, true) => Some(Access::ReadWrite),
            (true, false) => Some(Access::ReadOnly),
        }
    }
}

/// The access a request needs: `None` for the open routes (`GET /healthz` and the dashboard's
/// static shell, `GET /` and `GET /ui/*`), read-only for GETs and the three read-only POSTs,
/// read-write for everything else (including paths no route serves).
pub fn required(method: &Method, path: &str) -> Option<Access> {
    let read = method == Method::GET || method == Method::HEAD;
    if read && (path == "/healthz" || path == "/" || path == "/ui" || path.starts_with("/ui/")) {
        return None;
    }
    if read {
        return Some(Access::ReadOnly);
    }
    let segments: Vec<&str> = path.trim_end_matches('/').split('/').collect();
    let read_only_post = method == Method::POST
        && matches!(
            segments.as_slice(),
            ["", "v1", "automata", _, "filter"]
                | ["", "v1", "automata", _, "filter", "batch"]
                | ["", "v1", "automata", _, "simulate"]
        );
    Some(if read_only_post { Access::ReadOnly } else { Access::ReadWrite })
}

/// The middleware: with keys configured, every request but the open ones needs a key that grants
/// the access its route requires (401 without one, 403 for a read-only key on a write route).
pub async fn require_key(State(app): State<AppState>, req: Request, next: Next) -> Response {
    let keys = &app.config.api_keys;
    if !keys.enabled() {
        return next.run(req).await;
    }
    let Some(needed) = required(req.method(), req.uri().path()) else {
        return next.run(req).await;
    };
    let granted = match req.headers().get(header::AUTHORIZATION) {
        None => {
            return ApiError::Unauthorized(
                "this server requires an API key: send the header `Authorization: Bearer KEY`".into(),
            )
            .into_response()
        }
        Some(value) => {
            let bytes = value.as_bytes();
            let token = match bytes.get(..7) {
                Some(scheme) if scheme.eq_ignore_ascii_case(b"bearer ") => bytes[7..].trim_ascii(),
                _ => {
                    return ApiError::Unauthorized(
                        "the Authorization header must read `Bearer KEY` (another scheme or no key was sent)".into(),
                    )
                    .into_response()
                }
            };
            match keys.check(token) {
                Some(a) => a,
                None => {
                    return ApiError::Unauthorized("the API key is not one this server knows".into()).into_response()
                }
            }
        }
    };
    if granted < needed {
        return ApiError::Forbidden(format!(
            "a read-only key may not {} {}: this route needs a read-write (`rw`) key",
            req.method(),
            req.uri().path()
        ))
        .into_response();
    }
    next.run(req).await
}

#[cfg(test)]
mod tests {
    use super::*;

    fn keys(entries: &[&str]) -> Result<ApiKeys, KeyError> {
        ApiKeys::load(&entries.iter().map(|s| s.to_string()).collect::<Vec<_>>(), "--api-key", None)
    }

    #[test]
    fn entries_parse_and_check() {
        let k = keys(&["ro:readonly-key-0123456789", "rw:readwrite-key-0123456789"]).unwrap();
        assert!(k.enabled());
        assert_eq!(k.counts(), (1, 1));
        assert_eq!(k.check(b"readonly-key-0123456789"), Some(Access::ReadOnly));
        assert_eq!(k.check(b"readwrite-key-0123456789"), Some(Access::ReadWrite));
        assert_eq!(k.check(b"readwrite-key-012345678"), None);
        assert_eq!(k.check(b""), None);
        assert!(!format!("{k:?}").contains("readonly-key"));
    }

    #[test]
    fn bad_entries_are_refused_without_echoing_the_key() {
        let cases: &[(&str, &str)] = &[
            ("xx:abcdefghijklmnopqrstu", "expected `ro:KEY`"),
            ("abcdefghijklmnopqrstu", "expected `ro:KEY`"),
            ("ro:", "empty"),
            ("rw:short-key", "at least 16"),
            ("rw:has space inside the key", "character"),
            ("rw:has,comma-in-the-key-xx", "character"),
        ];
        for (entry, mention) in cases {
            let e = keys(&[entry]).unwrap_err().to_string();
            assert!(e.contains(mention), "{entry}: {e}");
            assert!(e.contains("--api-key entry 1"), "{entry}: {e}");
            let key = entry.split_once(':').map(|p| p.1).unwrap_or(entry);
            if !key.is_empty() {
                assert!(!e.contains(key), "{entry}: {e}");
            }
        }
    }

    #[test]
    fn routes_need_the_access_the_contract_gives_them() {
        let cases: &[(Method, &str, Option<Access>)] = &[
            (Method::GET, "/healthz", None),
            (Method::GET, "/", None),
            (Method::GET, "/ui/app.js", None),
            (Method::POST, "/healthz", Some(Access::ReadWrite)),
            (Method::GET, "/metrics", Some(Access::ReadOnly)),
            (Method::GET, "/v1/automata", Some(Access::ReadOnly)),
            (Method::GET, "/uix", Some(Access::ReadOnly)),
            (Method::POST, "/v1/automata/abc/filter", Some(Access::ReadOnly)),
            (Method::POST, "/v1/automata/abc/filter/batch", Some(Access::ReadOnly)),
            (Method::POST, "/v1/automata/abc/simulate", Some(Access::ReadOnly)),
            (Method::POST, "/v1/automata", Some(Access::ReadWrite)),
            (Method::DELETE, "/v1/automata/abc", Some(Access::ReadWrite)),
            (Method::DELETE, "/v1/jobs/abc", Some(Access::ReadWrite)),
            (Method::POST, "/v1/automata/abc/filter/other", Some(Access::ReadWrite)),
            (Method::PUT, "/v1/automata/abc/filter", Some(Access::ReadWrite)),
        ];
        for (m, p, want) in cases {
            assert_eq!(required(m, p), *want, "{m} {p}");
        }
    }
}
