//! The canonical form of a spec and its content id: the same spec, however it was written (key
//! order, number formats, defaults left out), has one canonical JSON text and one id.
//!
//! Owns: `SpecDoc::canonical_json` and `SpecDoc::content_id`. It must not change what a spec
//! means: the canonical text parses back into the same `SpecDoc`.

use serde_json::Value;
use sha2::{Digest, Sha256};

use super::doc::SpecDoc;

impl SpecDoc {
    /// The canonical JSON form: defaults filled, keys sorted, numbers in one format. It parses
    /// back into the same spec.
    pub fn canonical_json(&self) -> String {
        let v = serde_json::to_value(self).expect("a spec always serialises");
        canonical(&v)
    }

    /// The content id: the first 24 hex digits of the SHA-256 of the canonical JSON.
    pub fn content_id(&self) -> String {
        let digest = Sha256::digest(self.canonical_json().as_bytes());
        digest.iter().take(12).map(|b| format!("{b:02x}")).collect()
    }
}

/// Serialises a JSON value with sorted keys and every number as an `f64` in shortest form.
fn canonical(v: &Value) -> String {
    match v {
        Value::Object(map) => {
            let mut keys: Vec<&String> = map.keys().collect();
            keys.sort();
            let body: Vec<String> = keys
                .iter()
                .map(|k| format!("{}:{}", serde_json::to_string(k).expect("string"), canonical(&map[k.as_str()])))
                .collect();
            format!("{{{}}}", body.join(","))
        }
        Value::Array(items) => format!("[{}]", items.iter().map(canonical).collect::<Vec<_>>().join(",")),
        Value::Number(n) => match (n.as_u64(), n.as_i64()) {
            // Integer fields (grid points) stay integers; every f64 field serialises as a float.
            (Some(u), _) => u.to_string(),
            (None, Some(i)) => i.to_string(),
            _ => format!("{:?}", n.as_f64().unwrap_or(0.0)),
        },
        other => other.to_string(),
    }
}
