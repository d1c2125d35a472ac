//! The bad requests whose errors suggest what to do (the nearest valid name, the valid choices,
//! the flag to raise) and the mistakes of the values route: part of `tests/bad_input.rs`.

use super::*;

pub(super) fn cases(id: &str, job: &str) -> Vec<Case> {
    let filter = format!("/v1/automata/{id}/filter");
    let simulate = format!("/v1/automata/{id}/simulate");
    let good_q = json!({"mode": "dry", "state": [20, 22.5, 60], "u_nom": [3000]});
    let good_sim = json!({"mode": "dry", "state": [0, 30, 80], "controller": "switch_aware",
                          "nominal": ["0"], "dt": 0.05, "t_end": 1});
    let q = |edit: &dyn Fn(&mut Value)| {
        let mut v = good_q.clone();
        edit(&mut v);
        v
    };
    let sim = |edit: &dyn Fn(&mut Value)| {
        let mut v = good_sim.clone();
        edit(&mut v);
        v
    };
    vec![
        // --- Errors that suggest: the nearest valid name, the valid choices, the flag to raise.
        spec(
            "a near name in f",
            |v| v["modes"][0]["f"][0] = json!("vel"),
            (INVALID, "invalid_spec", "unknown name `vel` at position 0 (it is neither a state nor a param; did you mean `v`?)", Some("/modes/0/f/0")),
        ),
        spec(
            "a near function in cbf",
            |v| v["modes"][0]["cbf"] = json!("sine(v) + d"),
            (INVALID, "invalid_spec", "unknown function `sine` at position 0; did you mean `sin`?", Some("/modes/0/cbf")),
        ),
        spec(
            "a mode in another case in a transition",
            |v| v["transitions"][0]["to"] = json!("Ice"),
            (INVALID, "invalid_spec", "there is no mode named `Ice`: did you mean `ice`? The modes are `dry`, `ice`", Some("/transitions/0/to")),
        ),
        spec(
            "an unknown mode in a transition lists the modes",
            |v| v["transitions"][0]["from"] = json!("snow"),
            (INVALID, "invalid_spec", "there is no mode named `snow`; the modes are `dry`, `ice`", Some("/transitions/0/from")),
        ),
        spec(
            "grid points as strings",
            |v| v["grid"]["points"][1] = json!("51"),
            (INVALID, "invalid_spec", "expected a whole number (0 or more), got the string \"51\"", Some("/grid/points/1")),
        ),
        spec(
            "a near spec field",
            |v| {
                let m = v.as_object_mut().unwrap();
                let t = m.remove("transitions").unwrap();
                m.insert("transition".into(), t);
            },
            (INVALID, "invalid_spec", "unknown field `transition`: did you mean `transitions`? The fields here are", Some("/transition")),
        ),
        spec(
            "a near accuracy",
            |v| v["solver"]["accuracy"] = json!("hihg"),
            (INVALID, "invalid_spec", "unknown value `hihg`: did you mean `high`? The choices are `low`, `medium`, `high`, `very_high`", Some("/solver/accuracy")),
        ),
        spec(
            "a periodic axis that is not a state",
            |v| v["grid"]["periodic"] = json!(["P"]),
            (INVALID, "invalid_spec", "did you mean `p`? The states are `p`, `v`, `d`", Some("/grid/periodic/0")),
        ),
        spec(
            "a grid beyond the limit names the flag",
            |v| v["grid"]["points"] = json!([400, 400, 400]),
            (INVALID, "invalid_spec", "or start the server with a larger --max-grid-points", Some("/grid/points")),
        ),
        post_json(
            "a mode in another case",
            &filter,
            &q(&|v| v["mode"] = json!("Ice")),
            (INVALID, "unknown_mode", "there is no mode named `Ice`: did you mean `ice`? The modes are `dry`, `ice`", Some("/mode")),
        ),
        post_json(
            "an unknown mode lists the modes",
            &filter,
            &q(&|v| v["mode"] = json!("snow")),
            (INVALID, "unknown_mode", "there is no mode named `snow`; the modes are `dry`, `ice`", Some("/mode")),
        ),
        post_json(
            "an unknown next mode lists the transitions",
            &filter,
            &q(&|v| v["next"] = json!(["snow"])),
            (INVALID, "unknown_mode", "from `dry` the automaton switches to `ice`", Some("/next")),
        ),
        post_json(
            "next from a mode without transitions",
            &filter,
            &q(&|v| {
                v["mode"] = json!("ice");
                v["next"] = json!(["dry"]);
            }),
            (INVALID, "unknown_mode", "`ice` has no transition, so `next` can only be left out", Some("/next")),
        ),
        post_json(
            "a near filter field",
            &filter,
            &q(&|v| v["states"] = json!([1, 2, 3])),
            (INVALID, "invalid_request", "unknown field `states`: did you mean `state`? The fields here are `mode`, `state`, `u_nom`, `next`, `cbf`", Some("/states")),
        ),
        post_json(
            "a near cbf choice",
            &filter,
            &q(&|v| v["cbf"] = json!("switch-aware")),
            (INVALID, "invalid_request", "unknown value `switch-aware`: did you mean `switch_aware`? The choices are `switch_aware`, `local`, `global`", Some("/cbf")),
        ),
        post_json(
            "a state of strings in plain words",
            &filter,
            &q(&|v| v["state"] = json!(["20", 22.5, 60])),
            (INVALID, "invalid_request", "expected a number, got the string \"20\"", Some("/state/0")),
        ),
        post_json(
            "a near controller",
            &simulate,
            &sim(&|v| v["controller"] = json!("switch_awre")),
            (INVALID, "invalid_request", "did you mean `switch_aware`?", Some("/controller")),
        ),
        post_json(
            "a near name in a nominal control",
            &simulate,
            &sim(&|v| v["nominal"] = json!(["m*(30 - vel)"])),
            (INVALID, "invalid_expression", "unknown name `vel` at position 8; did you mean `v`?", Some("/nominal/0")),
        ),
        post_json(
            "an unknown simulate mode lists the modes",
            &simulate,
            &sim(&|v| v["mode"] = json!("wet")),
            (INVALID, "unknown_mode", "the modes are `dry`, `ice`", Some("/mode")),
        ),
        mentioning(
            raw("a job id as an automaton id", Method::GET, &format!("/v1/automata/{job}"), None, "", (404, "not_found", "", None)),
            format!("there is no automaton {job}: `{job}` is the id of a job, whose automaton is `{id}`"),
        ),
        raw(
            "a job id as an automaton id for the filter",
            Method::POST,
            &format!("/v1/automata/{job}/filter"),
            JSON,
            serde_json::to_vec(&good_q).unwrap(),
            (404, "not_found", "is the id of a job, whose automaton is", None),
        ),
        mentioning(
            raw("an automaton id as a job id", Method::GET, &format!("/v1/jobs/{id}"), None, "", (404, "not_found", "", None)),
            format!("there is no job {id}: `{id}` is the id of an automaton, whose job is `{job}`"),
        ),
        raw(
            "not an id at all",
            Method::GET,
            "/v1/jobs/null",
            None,
            "",
            (404, "not_found", "a job id is `j` and 20 hexadecimal digits", None),
        ),
        raw(
            "a near mode grid kind",
            Method::GET,
            &format!("/v1/automata/{id}/modes/dry/grids/saf"),
            None,
            "",
            (404, "not_found", "there is no mode grid `saf`: did you mean `safe`? A mode has `initial`, `local`, `safe`", None),
        ),
        raw(
            "a mode grid asked of a transition",
            Method::GET,
            &format!("/v1/automata/{id}/transitions/dry/ice/grids/safe"),
            None,
            "",
            (404, "not_found", "`safe` is a mode's grid: GET", None),
        ),
        raw(
            "a grid of a mode in another case",
            Method::GET,
            &format!("/v1/automata/{id}/modes/Dry/grids/safe"),
            None,
            "",
            (404, "not_found", "has no mode `Dry`: did you mean `dry`? Its modes are `dry`, `ice`", None),
        ),
        raw(
            "a grid of a transition that does not exist",
            Method::GET,
            &format!("/v1/automata/{id}/transitions/ice/dry/grids/refined"),
            None,
            "",
            (404, "not_found", "its transitions (FROM/TO) are `dry/ice`", None),
        ),
        // --- The values of a mode's grids at a state.
        raw(
            "values without a state",
            Method::GET,
            &format!("/v1/automata/{id}/modes/dry/values"),
            None,
            "",
            (400, "invalid_query", "one number per state (p,v,d)", Some("?state")),
        ),
        raw(
            "values of words",
            Method::GET,
            &format!("/v1/automata/{id}/modes/dry/values?state=a,b,c"),
            None,
            "",
            (400, "invalid_query", "got `a,b,c`", Some("?state")),
        ),
        raw(
            "values of a short state",
            Method::GET,
            &format!("/v1/automata/{id}/modes/dry/values?state=1,2"),
            None,
            "",
            (INVALID, "wrong_dimension", "needs 3 numbers (p,v,d), got 2", Some("?state")),
        ),
        raw(
            "values outside the grid",
            Method::GET,
            &format!("/v1/automata/{id}/modes/dry/values?state=0,99,50"),
            None,
            "",
            (INVALID, "outside_grid", "state v = 99 lies outside the grid's range [10, 40]", Some("?state")),
        ),
        raw(
            "values of NaN",
            Method::GET,
            &format!("/v1/automata/{id}/modes/dry/values?state=0,NaN,50"),
            None,
            "",
            (INVALID, "non_finite", "state v is not a finite number", Some("?state")),
        ),
        raw(
            "values of an unknown mode",
            Method::GET,
            &format!("/v1/automata/{id}/modes/icy/values?state=0,20,50"),
            None,
            "",
            (404, "not_found", "has no mode named `icy`: did you mean `ice`?", None),
        ),
    ]
}
