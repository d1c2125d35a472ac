//! The spec format: the examples validate, and every kind of mistake is refused with its kind and
//! its JSON pointer path.

use hycbf::spec::{Automaton, SpecLimits};
use hycbf::{SpecError, SpecErrorKind as K};
use serde_json::{json, Value};

fn acc() -> Value {
    serde_json::from_str(include_str!("../api/examples/acc.json")).unwrap()
}

fn check(spec: &Value) -> Result<Automaton, SpecError> {
    Automaton::from_json(spec.to_string().as_bytes())
}

fn expect(spec: Value, kind: K, path: &str) -> SpecError {
    match check(&spec) {
        Ok(_) => panic!("expected {kind:?} at {path}, but the spec validated"),
        Err(e) => {
            assert_eq!((e.kind, e.path.as_str()), (kind, path), "wrong error: {e}");
            assert!(!e.message.is_empty());
            e
        }
    }
}

/// Applies `edit` to a copy of the ACC example.
fn acc_with(edit: impl FnOnce(&mut Value)) -> Value {
    let mut v = acc();
    edit(&mut v);
    v
}

#[test]
fn the_examples_and_the_reference_validate() {
    let a = Automaton::from_json(include_bytes!("../api/examples/acc.json")).unwrap();
    assert_eq!(a.modes.len(), 2);
    assert_eq!(a.grid.shape(), &[36, 51, 51]);
    let d = Automaton::from_json(include_bytes!("../api/examples/dubins.json")).unwrap();
    assert_eq!(d.grid.shape(), &[50, 50, 41, 20]);
    assert!(d.grid.axis(2).periodic && !d.grid.axis(0).periodic);
    assert_eq!(d.modes[1].u_max, vec![0.2, 0.5]);
    let r = Automaton::from_json(include_bytes!("data/acc/spec.json")).unwrap();
    assert_eq!(r.transitions.len(), 1);
    assert_eq!(r.modes[0].u_min, vec![-0.3 * 1650.0 * 9.81]);
}

#[test]
fn malformed_json_is_named_as_such() {
    let e = Automaton::from_json(b"{\"name\": \"x\", ").unwrap_err();
    assert_eq!(e.kind, K::MalformedJson);
    let e = Automaton::from_json(format!("{} trailing", acc()).as_bytes()).unwrap_err();
    assert_eq!(e.kind, K::MalformedJson);
}

#[test]
fn type_errors_carry_their_path() {
    expect(acc_with(|v| v["modes"][1]["g"][0][0] = json!(3)), K::WrongType, "/modes/1/g/0/0");
    expect(acc_with(|v| v["grid"]["points"][2] = json!(-5)), K::WrongType, "/grid/points/2");
    expect(acc_with(|v| v["modes"][0]["alpha"] = json!("fast")), K::WrongType, "/modes/0/alpha");
    expect(acc_with(|v| v["states"] = json!("p")), K::WrongType, "/states");
    expect(acc_with(|v| v["solver"]["accuracy"] = json!("ultra")), K::WrongType, "/solver/accuracy");
}

#[test]
fn missing_and_unknown_fields_are_refused() {
    expect(
        acc_with(|v| {
            v["modes"][0].as_object_mut().unwrap().remove("cbf");
        }),
        K::WrongType,
        "/modes/0",
    );
    let e = expect(acc_with(|v| v["modes"][0]["colour"] = json!("red")), K::UnknownField, "/modes/0/colour");
    assert!(e.message.contains("colour"), "{}", e.message);
    expect(acc_with(|v| v["grid"]["spacing"] = json!(1)), K::UnknownField, "/grid/spacing");
    expect(acc_with(|v| v["extra"] = json!(1)), K::UnknownField, "/extra");
}

#[test]
fn numbers_out_of_range_are_refused() {
    let text = acc_with(|v| v["modes"][0]["alpha"] = json!("ALPHA")).to_string().replace("\"ALPHA\"", "1e400");
    let e = Automaton::from_json(text.as_bytes()).unwrap_err();
    assert_eq!(e.kind, K::NonFinite, "{e}");
    assert_eq!(e.path, "/modes/0/alpha");
    assert!(e.message.contains("out of range"), "{e}");
}

#[test]
fn expression_errors_name_the_token_and_position() {
    let e = expect(acc_with(|v| v["modes"][0]["cbf"] = json!("d - Th*w")), K::UnknownName, "/modes/0/cbf");
    assert!(e.message.contains("`w`") && e.message.contains("position 7"), "{}", e.message);
    let e = expect(acc_with(|v| v["modes"][1]["f"][2] = json!("v0 - * v")), K::Expression, "/modes/1/f/2");
    assert!(e.message.contains('*'), "{}", e.message);
    expect(acc_with(|v| v["modes"][0]["f"][0] = json!("v +")), K::Expression, "/modes/0/f/0");
    expect(acc_with(|v| v["modes"][0]["f"][0] = json!("frobnicate(v)")), K::Expression, "/modes/0/f/0");
    expect(acc_with(|v| v["modes"][0]["f"][0] = json!("atan2(v)")), K::Expression, "/modes/0/f/0");
    expect(acc_with(|v| v["global_cbf"] = json!("d - ")), K::Expression, "/global_cbf");
    expect(acc_with(|v| v["modes"][1]["constraint"] = json!("d - q")), K::UnknownName, "/modes/1/constraint");
    expect(acc_with(|v| v["modes"][0]["f"][0] = json!("")), K::Expression, "/modes/0/f/0");
}

#[test]
fn deep_nesting_is_refused_not_overflowed() {
    let deep = format!("{}v{}", "(".repeat(50_000), ")".repeat(50_000));
    let limits = SpecLimits::default();
    let spec = acc_with(|v| v["modes"][0]["f"][0] = json!(deep));
    let e = Automaton::from_json_with(spec.to_string().as_bytes(), &limits).unwrap_err();
    assert_eq!(e.path, "/modes/0/f/0");
}

#[test]
fn a_control_inside_the_flow_is_refused() {
    let e = expect(acc_with(|v| v["modes"][0]["f"][1] = json!("u/m")), K::ControlInDynamics, "/modes/0/f/1");
    assert!(e.message.contains("`u`"), "{}", e.message);
    expect(acc_with(|v| v["modes"][1]["g"][1][0] = json!("u")), K::ControlInDynamics, "/modes/1/g/1/0");
}

#[test]
fn dimensions_must_agree() {
    expect(acc_with(|v| v["modes"][0]["f"] = json!(["v", "0"])), K::Dimension, "/modes/0/f");
    expect(acc_with(|v| v["modes"][1]["g"] = json!([["0"], ["1/m"]])), K::Dimension, "/modes/1/g");
    expect(acc_with(|v| v["modes"][1]["g"][1] = json!(["1/m", "0"])), K::Dimension, "/modes/1/g/1");
    expect(acc_with(|v| v["modes"][0]["u_max"] = json!([1, 2])), K::Dimension, "/modes/0/u_max");
    expect(acc_with(|v| v["grid"]["lo"] = json!([0, 0])), K::Dimension, "/grid/lo");
    expect(acc_with(|v| v["grid"]["points"] = json!([5, 5, 5, 5])), K::Dimension, "/grid/points");
    let box_guard = json!({"box": {"lo": [100, null], "hi": [null, null, null]}});
    expect(acc_with(|v| v["transitions"][0]["guard"] = box_guard), K::Dimension, "/transitions/0/guard/box/lo");
}

#[test]
fn control_bounds_are_constant_and_ordered() {
    expect(acc_with(|v| v["modes"][0]["u_min"] = json!(["-v*m"])), K::NonConstantBound, "/modes/0/u_min/0");
    let e = expect(acc_with(|v| v["modes"][1]["u_min"] = json!([5000])), K::InvertedBounds, "/modes/1/u_min/0");
    assert!(e.message.contains("above u_max"), "{}", e.message);
    expect(acc_with(|v| v["modes"][0]["u_max"] = json!(["1/0"])), K::NonFinite, "/modes/0/u_max/0");
}

#[test]
fn names_are_identifiers_and_unique() {
    expect(acc_with(|v| v["states"][1] = json!("p")), K::DuplicateName, "/states/1");
    expect(acc_with(|v| v["controls"][0] = json!("d")), K::DuplicateName, "/controls/0");
    expect(acc_with(|v| v["modes"][1]["name"] = json!("dry")), K::DuplicateName, "/modes/1/name");
    expect(acc_with(|v| v["states"][0] = json!("2p")), K::InvalidName, "/states/0");
    expect(acc_with(|v| v["modes"][0]["name"] = json!("dry road")), K::InvalidName, "/modes/0/name");
    expect(acc_with(|v| v["states"][2] = json!("δ")), K::InvalidName, "/states/2");
    expect(acc_with(|v| v["params"]["v"] = json!(1)), K::DuplicateName, "/params/v");
}

#[test]
fn transitions_join_existing_distinct_modes() {
    expect(acc_with(|v| v["transitions"][0]["to"] = json!("snow")), K::UnknownMode, "/transitions/0/to");
    expect(acc_with(|v| v["transitions"][0]["from"] = json!("mud")), K::UnknownMode, "/transitions/0/from");
    expect(acc_with(|v| v["transitions"][0]["to"] = json!("dry")), K::SelfTransition, "/transitions/0/to");
    expect(
        acc_with(|v| {
            v["transitions"] = json!([{"from": "dry", "to": "ice", "guard": "p - 100"}, {"from": "dry", "to": "ice", "guard": "p - 50"}])
        }),
        K::DuplicateName,
        "/transitions/1",
    );
}

#[test]
fn guard_sets_are_checked_deeply() {
    let good = json!({"all": ["p - 100", {"not": {"box": {"lo": [null, null, null], "hi": [null, 5, null]}}}]});
    assert!(check(&acc_with(|v| v["transitions"][0]["guard"] = good)).is_ok());
    expect(acc_with(|v| v["transitions"][0]["guard"] = json!({"xor": ["p"]})), K::BadSet, "/transitions/0/guard/xor");
    expect(acc_with(|v| v["transitions"][0]["guard"] = json!({"all": []})), K::BadSet, "/transitions/0/guard/all");
    expect(acc_with(|v| v["transitions"][0]["guard"] = json!(42)), K::BadSet, "/transitions/0/guard");
    expect(
        acc_with(|v| v["transitions"][0]["guard"] = json!({"any": ["p - 100", "p - z"]})),
        K::UnknownName,
        "/transitions/0/guard/any/1",
    );
    expect(
        acc_with(|v| v["transitions"][0]["guard"] = json!({"box": {"lo": [5, null, null], "hi": [1, null, null]}})),
        K::BadSet,
        "/transitions/0/guard/box/lo/0",
    );
    let mut nested = json!("p - 100");
    for _ in 0..40 {
        nested = json!({"not": nested});
    }
    let e = check(&acc_with(|v| v["transitions"][0]["guard"] = nested)).unwrap_err();
    assert_eq!(e.kind, K::BadSet);
}

#[test]
fn grids_are_sane_and_bounded() {
    expect(acc_with(|v| v["grid"]["points"][1] = json!(2)), K::BadGrid, "/grid/points/1");
    expect(acc_with(|v| v["grid"]["hi"][0] = json!(-20)), K::BadGrid, "/grid/hi/0");
    expect(acc_with(|v| v["grid"]["periodic"] = json!(["theta"])), K::UnknownPeriodicAxis, "/grid/periodic/0");
    let e = expect(acc_with(|v| v["grid"]["points"] = json!([10000, 10000, 10000])), K::GridTooLarge, "/grid/points");
    assert!(e.message.contains("1000000000000 points"), "{}", e.message);
    let small = SpecLimits { max_grid_points: 1000, ..SpecLimits::default() };
    let e = Automaton::from_json_with(acc().to_string().as_bytes(), &small).unwrap_err();
    assert_eq!(e.kind, K::GridTooLarge);
}

#[test]
fn alpha_solver_and_refinement_settings_are_checked() {
    expect(acc_with(|v| v["modes"][0]["alpha"] = json!(-1)), K::BadAlpha, "/modes/0/alpha");
    expect(acc_with(|v| v["solver"]["cfl"] = json!(0)), K::BadSolver, "/solver/cfl");
    expect(acc_with(|v| v["solver"]["horizon"] = json!(-3)), K::BadSolver, "/solver/horizon");
    expect(acc_with(|v| v["solver"]["tolerance"] = json!(0)), K::BadSolver, "/solver/tolerance");
    expect(
        acc_with(|v| {
            v["modes"][0]["refine_cbf"] = json!(true);
            v["modes"][0].as_object_mut().unwrap().remove("constraint");
        }),
        K::MissingConstraint,
        "/modes/0/refine_cbf",
    );
    expect(acc_with(|v| v["modes"] = json!([])), K::Empty, "/modes");
    expect(acc_with(|v| v["params"]["m"] = json!(1e308 * 10.0)), K::WrongType, "/params/m");
    expect(acc_with(|v| v["units"] = json!({"q": "m"})), K::UnknownName, "/units/q");
}

#[test]
fn the_content_id_ignores_key_order_and_number_format() {
    let a = acc();
    let text = a.to_string();
    let reordered: Value = serde_json::from_str(&text).unwrap();
    let mut obj = reordered.as_object().unwrap().clone();
    let name = obj.remove("name").unwrap();
    obj.insert("name".into(), name);
    let b = Value::Object(obj);
    let text_b = b.to_string().replace("\"alpha\":5", "\"alpha\":5.0e0").replace("\"Th\":1.8", "\"Th\":1.80");
    assert_ne!(text, text_b);
    let ida = Automaton::from_json(text.as_bytes()).unwrap().id();
    let idb = Automaton::from_json(text_b.as_bytes()).unwrap().id();
    assert_eq!(ida, idb);
    assert_eq!(ida.len(), 24);
    let canonical = check(&a).unwrap().doc.canonical_json();
    assert_eq!(Automaton::from_json(canonical.as_bytes()).unwrap().id(), ida, "canonical JSON must parse back");
    let c = acc_with(|v| v["modes"][0]["alpha"] = json!(4.0));
    assert_ne!(Automaton::from_json(c.to_string().as_bytes()).unwrap().id(), ida);
    // Defaults filled in: an explicit default equals an omitted one.
    let d = acc_with(|v| v["solver"]["cfl"] = json!(0.75));
    let e = acc_with(|v| {
        v["solver"].as_object_mut().unwrap().remove("cfl");
    });
    assert_eq!(check(&d).unwrap().id(), check(&e).unwrap().id());
}

#[test]
fn resets_and_semantics_are_checked_with_their_paths() {
    let good = acc_with(|v| v["transitions"][0]["reset"] = json!(["p", "0.9 * v", "d"]));
    let aut = check(&good).unwrap();
    let mut after = [0.0; 3];
    aut.transitions[0].land(&aut.grid, &[100.0, 20.0, 50.0], &mut after);
    assert_eq!(after, [100.0, 18.0, 50.0]);
    assert_ne!(aut.id(), check(&acc()).unwrap().id(), "a reset changes the content id");
    expect(acc_with(|v| v["transitions"][0]["reset"] = json!(["p"])), K::Dimension, "/transitions/0/reset");
    expect(
        acc_with(|v| v["transitions"][0]["reset"] = json!(["p", "v", "w"])),
        K::UnknownName,
        "/transitions/0/reset/2",
    );
    expect(
        acc_with(|v| v["transitions"][0]["reset"] = json!(["p", "v*", "d"])),
        K::Expression,
        "/transitions/0/reset/1",
    );
    let e = expect(
        acc_with(|v| v["transitions"][0]["reset"] = json!(["p", "v", "1 / (d - 40)"])),
        K::NonFinite,
        "/transitions/0/reset/2",
    );
    assert!(e.message.contains("40"), "the message names the node: {}", e.message);
    expect(acc_with(|v| v["semantics"] = json!("eager")), K::WrongType, "/semantics");
    // `chained` is the default: naming it keeps the content id; `paper` changes it.
    let chained = check(&acc_with(|v| v["semantics"] = json!("chained"))).unwrap();
    assert_eq!(chained.id(), check(&acc()).unwrap().id());
    assert_eq!(chained.semantics, hycbf::spec::Semantics::Chained);
    let paper = check(&acc_with(|v| v["semantics"] = json!("paper"))).unwrap();
    assert_ne!(paper.id(), chained.id());
    assert_eq!(paper.semantics, hycbf::spec::Semantics::Paper);
}

#[test]
fn global_cbf_is_an_expression_or_refine_true_and_nothing_else() {
    use hycbf::spec::{GlobalCbf, GlobalCbfDoc};
    let given = check(&acc()).unwrap();
    assert!(matches!(given.global_cbf, Some(GlobalCbf::Given(_))) && !given.computes_global_cbf());
    let computed = check(&acc_with(|v| v["global_cbf"] = json!({"refine": true}))).unwrap();
    assert!(matches!(computed.global_cbf, Some(GlobalCbf::Computed)) && computed.computes_global_cbf());
    assert_eq!(computed.doc.global_cbf, Some(GlobalCbfDoc::Refine));
    // It reads back from its canonical form, and differs from the given one.
    let again = Automaton::from_json(computed.doc.canonical_json().as_bytes()).unwrap();
    assert_eq!(again.id(), computed.id());
    assert_ne!(computed.id(), given.id());
    let none = check(&acc_with(|v| v["global_cbf"] = Value::Null)).unwrap();
    assert!(none.global_cbf.is_none());

    let e = expect(acc_with(|v| v["global_cbf"] = json!({"refine": "yes"})), K::WrongType, "/global_cbf/refine");
    assert!(e.message.contains("true") && e.message.contains("yes"), "{}", e.message);
    let e = expect(acc_with(|v| v["global_cbf"] = json!({"refine": false})), K::WrongType, "/global_cbf/refine");
    assert!(e.message.contains("refine must be true"), "{}", e.message);
    let e = expect(acc_with(|v| v["global_cbf"] = json!({"refne": true})), K::UnknownField, "/global_cbf/refne");
    assert!(e.message.contains("refne") && e.message.contains("refine"), "{}", e.message);
    expect(acc_with(|v| v["global_cbf"] = json!({"refine": true, "grid": 2})), K::UnknownField, "/global_cbf/grid");
    let e = expect(acc_with(|v| v["global_cbf"] = json!({})), K::WrongType, "/global_cbf");
    assert!(e.message.contains("refine"), "{}", e.message);
    expect(acc_with(|v| v["global_cbf"] = json!(3)), K::WrongType, "/global_cbf");
    expect(acc_with(|v| v["global_cbf"] = json!(["refine"])), K::WrongType, "/global_cbf");
    // Computing it keeps every mode's constraint, so every mode needs one.
    let e = expect(
        acc_with(|v| {
            v["global_cbf"] = json!({"refine": true});
            v["modes"][1].as_object_mut().unwrap().remove("constraint");
        }),
        K::MissingConstraint,
        "/modes/1",
    );
    assert!(e.message.contains("`ice`") && e.message.contains("constraint"), "{}", e.message);
}
