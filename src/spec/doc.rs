//! The spec exactly as POSTed (docs/contract.md, "The spec"): the serde types that accept the documented
//! JSON and nothing else, their defaults, and the parse that puts a JSON pointer on every error.
//!
//! Owns: `SpecDoc` and its parts, and `SpecDoc::from_json`. It must not check meaning (names,
//! dimensions, expressions): `validate` does, with the paths this parse leaves.

use std::collections::BTreeMap;
use std::fmt;

use serde::de::{self, Deserializer, Visitor};
use serde::{Deserialize, Serialize};
use serde_json::Value;

use super::error::{escape_pointer, SpecError, SpecErrorKind};

/// The spec exactly as POSTed (docs/contract.md, "The spec"). Unknown fields are refused.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SpecDoc {
    pub name: String,
    pub states: Vec<String>,
    pub controls: Vec<String>,
    #[serde(default)]
    pub params: BTreeMap<String, f64>,
    pub modes: Vec<ModeDoc>,
    #[serde(default)]
    pub transitions: Vec<TransitionDoc>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub global_cbf: Option<GlobalCbfDoc>,
    /// What each transition is refined against (docs/contract.md, "The spec"). Left out of the
    /// canonical form when it is the default, so a spec that does not name it keeps its id.
    #[serde(default, skip_serializing_if = "SemanticsDoc::is_default")]
    pub semantics: SemanticsDoc,
    pub grid: GridDoc,
    #[serde(default)]
    pub solver: SolverDoc,
    /// Optional units per state or control name, used to label plots (an extension).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub units: BTreeMap<String, String>,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ModeDoc {
    pub name: String,
    pub f: Vec<String>,
    pub g: Vec<Vec<String>>,
    pub u_min: Vec<NumberOrExpr>,
    pub u_max: Vec<NumberOrExpr>,
    pub cbf: String,
    #[serde(default = "default_alpha")]
    pub alpha: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub constraint: Option<String>,
    #[serde(default)]
    pub refine_cbf: bool,
}

fn default_alpha() -> f64 {
    1.0
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct TransitionDoc {
    pub from: String,
    pub to: String,
    /// A SET (string, all, any, not, box); parsed during validation so that errors carry paths.
    pub guard: Value,
    /// The state after the switch as n expressions of the state before it (default: the identity).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reset: Option<Vec<String>>,
}

/// `semantics`: `chained` refines each transition against the next mode's certified set `C*_q'`
/// (cycles iterated to a fixed point); `paper` against its local set `C_q'`, as Algorithm 1.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq, Default)]
#[serde(rename_all = "snake_case")]
pub enum SemanticsDoc {
    #[default]
    Chained,
    Paper,
}

impl SemanticsDoc {
    fn is_default(&self) -> bool {
        *self == SemanticsDoc::Chained
    }

    /// The name on the wire.
    pub fn as_str(self) -> &'static str {
        match self {
            SemanticsDoc::Chained => "chained",
            SemanticsDoc::Paper => "paper",
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct GridDoc {
    pub lo: Vec<f64>,
    pub hi: Vec<f64>,
    pub points: Vec<u64>,
    #[serde(default)]
    pub periodic: Vec<String>,
}

#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum AccuracyDoc {
    Low,
    Medium,
    High,
    VeryHigh,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SolverDoc {
    #[serde(default = "default_accuracy")]
    pub accuracy: AccuracyDoc,
    #[serde(default = "default_horizon")]
    pub horizon: f64,
    #[serde(default = "default_tolerance")]
    pub tolerance: f64,
    #[serde(default = "default_cfl")]
    pub cfl: f64,
    /// Stop a solve once it has converged (docs/method.md); false runs every solve to `horizon`.
    #[serde(default = "default_true")]
    pub stop_on_convergence: bool,
}

fn default_accuracy() -> AccuracyDoc {
    AccuracyDoc::High
}

fn default_horizon() -> f64 {
    20.0
}

fn default_tolerance() -> f64 {
    1e-3
}

fn default_cfl() -> f64 {
    0.75
}

fn default_true() -> bool {
    true
}

impl Default for SolverDoc {
    fn default() -> Self {
        SolverDoc {
            accuracy: default_accuracy(),
            horizon: default_horizon(),
            tolerance: default_tolerance(),
            cfl: default_cfl(),
            stop_on_convergence: true,
        }
    }
}

/// `global_cbf`: one CBF for every mode, either an expression (trusted, as a mode's `cbf` is) or
/// `{"refine": true}`, computed by the solver as the largest set every mode can keep inside every
/// mode's `constraint`. Anything else is refused with the path of what is wrong.
#[derive(Debug, Clone, PartialEq)]
pub enum GlobalCbfDoc {
    Expr(String),
    Refine,
}

impl Serialize for GlobalCbfDoc {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeMap;
        match self {
            GlobalCbfDoc::Expr(e) => s.serialize_str(e),
            GlobalCbfDoc::Refine => {
                let mut map = s.serialize_map(Some(1))?;
                map.serialize_entry("refine", &true)?;
                map.end()
            }
        }
    }
}

impl<'de> Deserialize<'de> for GlobalCbfDoc {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = GlobalCbfDoc;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str(r#"an expression string or {"refine": true}"#)
            }
            fn visit_str<E: de::Error>(self, v: &str) -> Result<GlobalCbfDoc, E> {
                Ok(GlobalCbfDoc::Expr(v.to_string()))
            }
            fn visit_map<A: de::MapAccess<'de>>(self, mut map: A) -> Result<GlobalCbfDoc, A::Error> {
                let mut refine = false;
                while let Some(key) = map.next_key::<String>()? {
                    // Read through the value, so that an error carries the key in its path.
                    if key == "refine" && !refine {
                        map.next_value_seed(RefineTrue)?;
                        refine = true;
                    } else if key == "refine" {
                        return Err(de::Error::duplicate_field("refine"));
                    } else {
                        map.next_value_seed(UnknownKey(key))?;
                    }
                }
                if refine {
                    Ok(GlobalCbfDoc::Refine)
                } else {
                    Err(de::Error::missing_field("refine"))
                }
            }
        }
        d.deserialize_any(V)
    }
}

/// The value of `refine`: `true` and nothing else.
struct RefineTrue;

impl<'de> de::DeserializeSeed<'de> for RefineTrue {
    type Value = ();
    fn deserialize<D: Deserializer<'de>>(self, d: D) -> Result<(), D::Error> {
        if bool::deserialize(d)? {
            Ok(())
        } else {
            Err(de::Error::custom(
                r#"refine must be true ({"refine": true} computes the global CBF; leave global_cbf out for none)"#,
            ))
        }
    }
}

/// A key of `{"refine": true}` that is not `refine`: refused as an unknown field at its own path.
struct UnknownKey(String);

impl<'de> de::DeserializeSeed<'de> for UnknownKey {
    type Value = ();
    fn deserialize<D: Deserializer<'de>>(self, _d: D) -> Result<(), D::Error> {
        Err(de::Error::unknown_field(&self.0, &["refine"]))
    }
}

/// A control bound: a number or a constant expression of the params.
#[derive(Debug, Clone, PartialEq)]
pub enum NumberOrExpr {
    Number(f64),
    Expr(String),
}

impl Serialize for NumberOrExpr {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            NumberOrExpr::Number(x) => s.serialize_f64(*x),
            NumberOrExpr::Expr(e) => s.serialize_str(e),
        }
    }
}

impl<'de> Deserialize<'de> for NumberOrExpr {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = NumberOrExpr;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("a number or a constant expression string")
            }
            fn visit_f64<E: de::Error>(self, v: f64) -> Result<NumberOrExpr, E> {
                Ok(NumberOrExpr::Number(v))
            }
            fn visit_i64<E: de::Error>(self, v: i64) -> Result<NumberOrExpr, E> {
                Ok(NumberOrExpr::Number(v as f64))
            }
            fn visit_u64<E: de::Error>(self, v: u64) -> Result<NumberOrExpr, E> {
                Ok(NumberOrExpr::Number(v as f64))
            }
            fn visit_str<E: de::Error>(self, v: &str) -> Result<NumberOrExpr, E> {
                Ok(NumberOrExpr::Expr(v.to_string()))
            }
        }
        d.deserialize_any(V)
    }
}

impl SpecDoc {
    /// Parses JSON text into the wire format, with JSON-pointer paths on every error.
    pub fn from_json(text: &[u8]) -> Result<SpecDoc, SpecError> {
        let mut de = serde_json::Deserializer::from_slice(text);
        let doc: SpecDoc = serde_path_to_error::deserialize(&mut de).map_err(|e| {
            let path = pointer_from_path(e.path());
            let inner = e.into_inner();
            let kind = match inner.classify() {
                _ if inner.to_string().starts_with("number out of range") => SpecErrorKind::NonFinite,
                serde_json::error::Category::Syntax | serde_json::error::Category::Eof => SpecErrorKind::MalformedJson,
                _ if inner.to_string().starts_with("unknown field") => SpecErrorKind::UnknownField,
                _ => SpecErrorKind::WrongType,
            };
            SpecError::new(kind, path, strip_position(&inner))
        })?;
        de.end().map_err(|e| SpecError::new(SpecErrorKind::MalformedJson, "/", strip_position(&e)))?;
        Ok(doc)
    }
}

/// A serde path as a JSON pointer (RFC 6901), `/` for the root.
pub(crate) fn pointer_from_path(path: &serde_path_to_error::Path) -> String {
    use serde_path_to_error::Segment;
    let mut out = String::new();
    for seg in path.iter() {
        match seg {
            Segment::Seq { index } => out.push_str(&format!("/{index}")),
            Segment::Map { key } => out.push_str(&format!("/{}", escape_pointer(key))),
            Segment::Enum { variant } => out.push_str(&format!("/{}", escape_pointer(variant))),
            Segment::Unknown => {}
        }
    }
    if out.is_empty() {
        "/".into()
    } else {
        out
    }
}

/// serde_json's message in plain words (`crate::json_errors`), its "at line L column C" suffix
/// replaced by the line and column in parentheses.
fn strip_position(e: &serde_json::Error) -> String {
    let msg = crate::json_errors::describe(e);
    if e.line() > 0 {
        format!("{msg} (line {}, column {})", e.line(), e.column())
    } else {
        msg
    }
}
