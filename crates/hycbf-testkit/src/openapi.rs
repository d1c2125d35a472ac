//! The product's OpenAPI document (`api/openapi.json`) as tests read it: which operation a concrete
//! request is, and whether the document lists the status the server answered it with.
//!
//! Owns: matching a method and a concrete path (`/v1/automata/abc/filter`) to a path template of
//! the document (literal segments before `{params}`), and the check that an answer's status is one
//! of the operation's documented responses. It must not decide what the server should answer: the
//! tests send the requests and assert the statuses; this only holds the document to them.

use serde_json::Value;

/// The OpenAPI document.
pub struct Document {
    doc: Value,
}

impl Document {
    /// The document of the repository (`api/openapi.json`), as `hycbf` embeds it.
    pub fn product() -> Document {
        let doc = serde_json::from_str(hycbf::service::openapi::DOCUMENT).expect("api/openapi.json is JSON");
        Document { doc }
    }

    /// The JSON value.
    pub fn value(&self) -> &Value {
        &self.doc
    }

    /// The path template that serves `path` (its query string ignored): the one whose literal
    /// segments all match, preferring literal segments to parameters from the left.
    pub fn template(&self, path: &str) -> Option<&str> {
        let path = path.split('?').next().unwrap_or(path);
        let segments: Vec<&str> = path.split('/').collect();
        let paths = self.doc["paths"].as_object()?;
        let mut best: Option<(&str, Vec<bool>)> = None;
        for template in paths.keys() {
            let parts: Vec<&str> = template.split('/').collect();
            if parts.len() != segments.len() {
                continue;
            }
            let mut literal = Vec::with_capacity(parts.len());
            let mut fits = true;
            for (p, s) in parts.iter().zip(&segments) {
                let param = p.starts_with('{') && p.ends_with('}');
                // `{id}` matches a non-empty segment; a template's literal tail such as `plot.svg`
                // must match exactly.
                if !(param && !s.is_empty() || p == s) {
                    fits = false;
                    break;
                }
                literal.push(!param);
            }
            if fits && best.as_ref().is_none_or(|(_, b)| literal > *b) {
                best = Some((template.as_str(), literal));
            }
        }
        best.map(|(t, _)| t)
    }

    /// The operation object of `method` at the template serving `path`, with the template.
    pub fn operation(&self, method: &str, path: &str) -> Option<(&str, &Value)> {
        let template = self.template(path)?;
        let op = &self.doc["paths"][template][method.to_lowercase()];
        op.is_object().then_some((template, op))
    }

    /// Ok when the document lists `status` among the responses of `method path`; otherwise what is
    /// missing, in words. Paths no operation serves are not checked (the router answers them
    /// `no_route` or `method_not_allowed`, documented once for the whole API).
    pub fn check_status(&self, method: &str, path: &str, status: u16) -> Result<(), String> {
        let Some((template, op)) = self.operation(method, path) else { return Ok(()) };
        let responses = &op["responses"];
        let listed = responses.get(status.to_string()).is_some()
            || responses.get(format!("{}XX", status / 100)).is_some()
            || responses.get("default").is_some();
        if listed {
            Ok(())
        } else {
            let known: Vec<&String> = responses.as_object().map(|m| m.keys().collect()).unwrap_or_default();
            Err(format!(
                "api/openapi.json does not list {status} for {} {template} (it lists {known:?})",
                method.to_uppercase()
            ))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn concrete_paths_find_their_templates() {
        let d = Document::product();
        assert_eq!(d.template("/v1/automata"), Some("/v1/automata"));
        assert_eq!(d.template("/v1/automata/abc?x=1"), Some("/v1/automata/{id}"));
        assert_eq!(d.template("/v1/automata/abc/filter/batch"), Some("/v1/automata/{id}/filter/batch"));
        assert_eq!(d.template("/v1/automata/abc/plot.svg"), Some("/v1/automata/{id}/plot.svg"));
        assert_eq!(d.template("/v1/automata/abc/grids"), Some("/v1/automata/{id}/grids"));
        assert_eq!(d.template("/v2/automata"), None);
        assert!(d.check_status("POST", "/v1/automata/abc/filter", 422).is_ok());
        assert!(d.check_status("POST", "/v1/automata/abc/filter", 299).is_err());
        assert!(d.check_status("PUT", "/v1/automata", 405).is_ok(), "no such operation: not checked");
    }
}
