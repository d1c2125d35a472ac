//! serde's messages about JSON of the wrong shape, in plain words: `expected a whole number, got
//! the string "51"` rather than `invalid type: string "51", expected u64`; an unknown field or
//! value with the valid ones and the nearest of them.
//!
//! Owns: this rewording, and taking serde_json's `at line L column C` off a message (the callers
//! give a JSON pointer instead). It must not decide an error's code or path: the spec parse and the
//! wire layer do, and a message it does not recognise (a syntax error) is passed on as serde wrote
//! it.

use crate::suggest;

/// The message of a serde_json error in plain words, without its position.
pub fn describe(e: &serde_json::Error) -> String {
    plain(&without_position(&e.to_string()))
}

/// `message` without serde_json's trailing ` at line L column C`.
pub fn without_position(message: &str) -> String {
    match message.rfind(" at line ") {
        Some(i) if message[i + 9..].contains(" column ") => message[..i].to_string(),
        _ => message.to_string(),
    }
}

/// A serde message rewritten in plain words (unchanged when it is not one of serde's shapes).
pub fn plain(message: &str) -> String {
    if let Some(rest) = message.strip_prefix("invalid type: ") {
        if let Some((got, expected)) = rest.split_once(", expected ") {
            return format!("expected {}, got {}", expected_words(expected), got_words(got));
        }
    }
    if let Some(rest) = message.strip_prefix("invalid value: ") {
        if let Some((got, expected)) = rest.split_once(", expected ") {
            return format!("expected {}, got {}", expected_words(expected), got_words(got));
        }
    }
    if let Some(rest) = message.strip_prefix("invalid length ") {
        if let Some((len, expected)) = rest.split_once(", expected ") {
            let items = if len == "1" { "entry" } else { "entries" };
            return format!("expected {}, got a list of {len} {items}", expected_words(expected));
        }
    }
    if let Some(rest) = message.strip_prefix("unknown variant ") {
        if let Some((name, expected)) = rest.split_once(", expected ") {
            return unknown("value", unquote(name), &quoted_names(expected), "the choices are");
        }
    }
    if let Some(rest) = message.strip_prefix("unknown field ") {
        if let Some((name, expected)) = rest.split_once(", expected ") {
            return unknown("field", unquote(name), &quoted_names(expected), "the fields here are");
        }
        if let Some(name) = rest.strip_suffix(", there are no fields") {
            return format!("unknown field `{}`: this object has no fields", unquote(name));
        }
    }
    message.to_string()
}

fn unknown(what: &str, name: &str, valid: &[&str], listed: &str) -> String {
    suggest::unknown(&format!("unknown {what} `{name}`"), name, valid, listed)
}

/// The names in serde's "`a`", "`a` or `b`", "one of `a`, `b`, `c`".
fn quoted_names(s: &str) -> Vec<&str> {
    s.split('`').skip(1).step_by(2).collect()
}

fn unquote(s: &str) -> &str {
    s.trim().trim_start_matches('`').trim_end_matches('`')
}

/// serde's name of the type it wanted, in words.
fn expected_words(expected: &str) -> String {
    let e = expected.trim();
    let words = match e {
        "u8" | "u16" | "u32" | "u64" | "u128" | "usize" => "a whole number (0 or more)",
        "i8" | "i16" | "i32" | "i64" | "i128" | "isize" => "a whole number",
        "f32" | "f64" => "a number",
        "a string" | "a borrowed string" | "string" | "a character" | "char" => "a string",
        "a boolean" | "bool" => "true or false",
        "a sequence" | "sequence" => "a list (a JSON array)",
        "a map" | "map" => "an object",
        "unit" => "null",
        "option" => "a value or null",
        "variant identifier" => "a string naming one of the choices",
        _ if e.starts_with("struct ") || e.starts_with("a map ") => "an object",
        _ if e.starts_with("enum ") => "a string naming one of the choices",
        _ if e.starts_with("tuple of ") || e.starts_with("a tuple of ") => {
            let n = e.trim_start_matches("a ").trim_start_matches("tuple of ").trim_end_matches(" elements");
            return format!("a list of {n}");
        }
        _ => return e.to_string(),
    };
    words.to_string()
}

/// serde's description of the value it found, in words.
fn got_words(got: &str) -> String {
    let g = got.trim();
    let inner = |prefix: &str| g.strip_prefix(prefix).map(|v| v.trim_matches('`').to_string());
    if let Some(v) = inner("integer ").or_else(|| inner("floating point ")) {
        return format!("the number {v}");
    }
    if let Some(v) = inner("boolean ") {
        return v;
    }
    if let Some(v) = g.strip_prefix("string ") {
        return format!("the string {v}");
    }
    if let Some(v) = inner("character ").or_else(|| inner("char ")) {
        return format!("the string \"{v}\"");
    }
    match g {
        "sequence" => "a list".into(),
        "map" => "an object".into(),
        "null" | "unit" | "unit value" => "null".into(),
        _ => g.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct Doc {
        points: Vec<u64>,
        name: Option<String>,
        next: Option<Vec<String>>,
        cbf: Option<Choice>,
        flag: Option<bool>,
        x: Option<f64>,
    }

    #[derive(Debug, serde::Deserialize)]
    #[serde(rename_all = "snake_case")]
    enum Choice {
        SwitchAware,
        Local,
        Global,
    }

    fn err(json: &str) -> String {
        describe(&serde_json::from_str::<Doc>(json).unwrap_err())
    }

    #[test]
    fn type_errors_are_written_in_plain_words() {
        assert_eq!(err(r#"{"points": ["51"]}"#), r#"expected a whole number (0 or more), got the string "51""#);
        assert_eq!(err(r#"{"points": [-5]}"#), "expected a whole number (0 or more), got the number -5");
        assert_eq!(err(r#"{"points": [1.5]}"#), "expected a whole number (0 or more), got the number 1.5");
        assert_eq!(err(r#"{"points": "p"}"#), r#"expected a list (a JSON array), got the string "p""#);
        assert_eq!(err(r#"{"points": [], "name": 5}"#), "expected a string, got the number 5");
        assert_eq!(err(r#"{"points": [], "next": "ice"}"#), r#"expected a list (a JSON array), got the string "ice""#);
        assert_eq!(err(r#"{"points": [], "flag": "yes"}"#), r#"expected true or false, got the string "yes""#);
        assert_eq!(err(r#"{"points": [], "x": {}}"#), "expected a number, got an object");
        assert_eq!(err(r#""5""#), r#"expected an object, got the string "5""#);
        assert_eq!(err(r#"{"points": [null]}"#), "expected a whole number (0 or more), got null");
    }

    #[test]
    fn unknown_fields_and_values_list_the_valid_ones() {
        assert_eq!(
            err(r#"{"points": [], "cbf": "switch-aware"}"#),
            "unknown value `switch-aware`: did you mean `switch_aware`? The choices are `switch_aware`, `local`, `global`"
        );
        assert_eq!(
            err(r#"{"points": [], "cbf": "banana"}"#),
            "unknown value `banana`; the choices are `switch_aware`, `local`, `global`"
        );
        assert_eq!(
            err(r#"{"point": []}"#),
            "unknown field `point`: did you mean `points`? The fields here are `points`, `name`, `next`, `cbf`, `flag`, `x`"
        );
        assert!(
            err(r#"{"points": [], "colour": 1}"#).starts_with("unknown field `colour`; the fields here are `points`")
        );
        // What serde_json says about syntax passes unchanged, without its position.
        assert_eq!(err(r#"{"points": [1,"#), "EOF while parsing a value");
        assert_eq!(err(r#"{"points": [1]} x"#), "trailing characters");
        assert_eq!(plain("missing field `queries`"), "missing field `queries`");
        assert_eq!(without_position("expected value at line 1 column 2"), "expected value");
        assert_eq!(without_position("the word at line"), "the word at line");
    }
}
