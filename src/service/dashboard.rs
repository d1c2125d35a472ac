//! The dashboard: a static HTML, CSS and JavaScript shell served at `GET /` and `GET /ui/{file}`.
//!
//! Owns: the embedded files (`assets/dashboard/`, compiled into the binary with `include_bytes!`
//! so the server needs no network and no files beside it; the example specs and the scenarios
//! `hycbf demo` runs on them, written once from `demo::CASES`), their content types, and their
//! cache headers (every answer carries a strong `ETag` and `Cache-Control: no-cache`, so a browser
//! revalidates with `If-None-Match` and gets a 304 until the binary changes). The shell holds no
//! data: every number it shows, it fetches from the API with the user's key. It must not read the
//! store or know anything about stored automata.

use std::sync::OnceLock;

use axum::http::{header, HeaderMap, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use sha2::{Digest, Sha256};

use super::errors::ApiError;
use super::extract::Path;

/// One embedded file.
struct Asset {
    name: &'static str,
    content_type: &'static str,
    body: Body,
}

/// What a file holds: bytes compiled in, or the demo's scenarios written once from `demo::CASES`.
enum Body {
    Bytes(&'static [u8]),
    Scenarios,
}

impl Asset {
    fn bytes(&self) -> &'static [u8] {
        match self.body {
            Body::Bytes(b) => b,
            Body::Scenarios => {
                static JSON: OnceLock<String> = OnceLock::new();
                JSON.get_or_init(crate::demo::scenarios_json).as_bytes()
            }
        }
    }
}

const JS: &str = "text/javascript; charset=utf-8";

/// Every file under `/ui/`, by name. The examples are the repository's own `api/examples/`, with
/// the scenario of each that `hycbf demo` runs.
static ASSETS: &[Asset] = &[
    Asset {
        name: "index.html",
        content_type: "text/html; charset=utf-8",
        body: Body::Bytes(include_bytes!("../../assets/dashboard/index.html")),
    },
    Asset {
        name: "style.css",
        content_type: "text/css; charset=utf-8",
        body: Body::Bytes(include_bytes!("../../assets/dashboard/style.css")),
    },
    Asset { name: "app.js", content_type: JS, body: Body::Bytes(include_bytes!("../../assets/dashboard/app.js")) },
    Asset { name: "api.js", content_type: JS, body: Body::Bytes(include_bytes!("../../assets/dashboard/api.js")) },
    Asset { name: "dom.js", content_type: JS, body: Body::Bytes(include_bytes!("../../assets/dashboard/dom.js")) },
    Asset { name: "list.js", content_type: JS, body: Body::Bytes(include_bytes!("../../assets/dashboard/list.js")) },
    Asset {
        name: "submit.js",
        content_type: JS,
        body: Body::Bytes(include_bytes!("../../assets/dashboard/submit.js")),
    },
    Asset {
        name: "jsonpos.js",
        content_type: JS,
        body: Body::Bytes(include_bytes!("../../assets/dashboard/jsonpos.js")),
    },
    Asset {
        name: "automaton.js",
        content_type: JS,
        body: Body::Bytes(include_bytes!("../../assets/dashboard/automaton.js")),
    },
    Asset {
        name: "report.js",
        content_type: JS,
        body: Body::Bytes(include_bytes!("../../assets/dashboard/report.js")),
    },
    Asset {
        name: "slices.js",
        content_type: JS,
        body: Body::Bytes(include_bytes!("../../assets/dashboard/slices.js")),
    },
    Asset {
        name: "simulate.js",
        content_type: JS,
        body: Body::Bytes(include_bytes!("../../assets/dashboard/simulate.js")),
    },
    Asset { name: "chain.js", content_type: JS, body: Body::Bytes(include_bytes!("../../assets/dashboard/chain.js")) },
    Asset {
        name: "favicon.svg",
        content_type: "image/svg+xml",
        body: Body::Bytes(include_bytes!("../../assets/dashboard/favicon.svg")),
    },
    Asset {
        name: "example-acc.json",
        content_type: "application/json",
        body: Body::Bytes(crate::examples::ACC.as_bytes()),
    },
    Asset {
        name: "example-dubins.json",
        content_type: "application/json",
        body: Body::Bytes(crate::examples::DUBINS.as_bytes()),
    },
    Asset {
        name: "example-ring.json",
        content_type: "application/json",
        body: Body::Bytes(crate::examples::RING.as_bytes()),
    },
    Asset { name: "example-scenarios.json", content_type: "application/json", body: Body::Scenarios },
];

/// The strong ETag of every asset, computed once (a quoted SHA-256 prefix of its bytes).
fn etags() -> &'static [String] {
    static TAGS: OnceLock<Vec<String>> = OnceLock::new();
    TAGS.get_or_init(|| {
        ASSETS
            .iter()
            .map(|a| {
                let digest = Sha256::digest(a.bytes());
                let hex: String = digest.iter().take(12).map(|b| format!("{b:02x}")).collect();
                format!("\"{hex}\"")
            })
            .collect()
    })
}

/// The names of the embedded files, for tests and docs.
pub fn asset_names() -> impl Iterator<Item = &'static str> {
    ASSETS.iter().map(|a| a.name)
}

fn serve(index: usize, headers: &HeaderMap) -> Response {
    let asset = &ASSETS[index];
    let etag = &etags()[index];
    let matches = headers
        .get(header::IF_NONE_MATCH)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.split(',').any(|t| t.trim() == etag || t.trim() == "*"));
    let mut resp = if matches { StatusCode::NOT_MODIFIED.into_response() } else { asset.bytes().into_response() };
    let h = resp.headers_mut();
    h.insert(header::CONTENT_TYPE, HeaderValue::from_static(asset.content_type));
    h.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-cache"));
    h.insert(header::X_CONTENT_TYPE_OPTIONS, HeaderValue::from_static("nosniff"));
    if let Ok(v) = HeaderValue::from_str(etag) {
        h.insert(header::ETAG, v);
    }
    if asset.name == "index.html" {
        // Scripts, styles and pictures come from this server only; SVGs are shown as blob: or inline.
        h.insert(
            header::CONTENT_SECURITY_POLICY,
            HeaderValue::from_static(
                "default-src 'self'; img-src 'self' blob: data:; style-src 'self' 'unsafe-inline'; \
                 object-src 'none'; base-uri 'none'; frame-ancestors 'none'",
            ),
        );
    }
    resp
}

/// `GET /`: the dashboard's page.
pub async fn index(headers: HeaderMap) -> Response {
    serve(0, &headers)
}

/// `GET /ui/{file}`: one embedded file, 404 for any other name.
pub async fn asset(Path(file): Path<String>, headers: HeaderMap) -> Result<Response, ApiError> {
    match ASSETS.iter().position(|a| a.name == file) {
        Some(i) => Ok(serve(i, &headers)),
        None => Err(ApiError::NotFound(format!(
            "the dashboard has no file `{file}` (it has {})",
            asset_names().collect::<Vec<_>>().join(", ")
        ))),
    }
}
