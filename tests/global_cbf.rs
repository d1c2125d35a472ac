//! The global CBF, computed: the level-set solve whose Hamiltonian is minimised over the modes
//! (`levelset::solve_min_over`), against the mathematics it must reproduce. One mode is the
//! ordinary solve bit for bit; modes with the same drift and nested control boxes give the
//! weaker mode's kernel; double integrators with two brakes, or with a push that helps one
//! direction and hinders the other, give closed-form kernels within a cell. The synthesis-level
//! checks (the grid `global` of a spec) are at the end.

use std::f64::consts::PI;
use std::sync::atomic::AtomicBool;

use hycbf::grid::{Axis, Grid};
use hycbf::levelset::{solve, solve_min_over, Accuracy, ControlAffine, SolveReport, SolverConfig};
use hycbf::synthesis::{reserve, tighten};
use hycbf::{synthesize, Automaton};

const LEVELS: [Accuracy; 4] = [Accuracy::Low, Accuracy::Medium, Accuracy::High, Accuracy::VeryHigh];

fn axis(lo: f64, hi: f64, points: usize) -> Axis {
    Axis { lo, hi, points, periodic: false }
}

fn config(accuracy: Accuracy, horizon: f64) -> SolverConfig {
    SolverConfig { accuracy, cfl: 0.75, horizon, tolerance: 1e-3, stop_on_convergence: false }
}

fn over(grid: &Grid, modes: &[&dyn ControlAffine], l: &[f32], cfg: &SolverConfig) -> (Vec<f32>, SolveReport) {
    solve_min_over(grid, modes, l, l, cfg, &mut |_| true).expect("solve over modes")
}

// ---------------------------------------------------------------------------------------------
// Dynamics.

/// `x' = v, v' = push + u`, `u_min <= u <= u_max`.
struct DoubleIntegrator {
    push: f64,
    lo: [f64; 1],
    hi: [f64; 1],
}

impl DoubleIntegrator {
    fn new(push: f64, lo: f64, hi: f64) -> Self {
        DoubleIntegrator { push, lo: [lo], hi: [hi] }
    }
}

impl ControlAffine for DoubleIntegrator {
    fn n_states(&self) -> usize {
        2
    }
    fn n_controls(&self) -> usize {
        1
    }
    fn eval(&self, x: &[f64], f: &mut [f64], g: &mut [f64]) {
        f[0] = x[1];
        f[1] = self.push;
        g[0] = 0.0;
        g[1] = 1.0;
    }
    fn u_min(&self) -> &[f64] {
        &self.lo
    }
    fn u_max(&self) -> &[f64] {
        &self.hi
    }
}

/// A car at constant speed `x' = v cos(theta), y' = v sin(theta)`, turning `theta' = omega` with
/// `omega` in `[lo, hi]`.
struct Car {
    v: f64,
    lo: [f64; 1],
    hi: [f64; 1],
}

impl ControlAffine for Car {
    fn n_states(&self) -> usize {
        3
    }
    fn n_controls(&self) -> usize {
        1
    }
    fn eval(&self, x: &[f64], f: &mut [f64], g: &mut [f64]) {
        f[0] = self.v * x[2].cos();
        f[1] = self.v * x[2].sin();
        f[2] = 0.0;
        g[0] = 0.0;
        g[1] = 0.0;
        g[2] = 1.0;
    }
    fn u_min(&self) -> &[f64] {
        &self.lo
    }
    fn u_max(&self) -> &[f64] {
        &self.hi
    }
}

// ---------------------------------------------------------------------------------------------
// Comparing sets.

/// Nodes whose sign differs between `a` and `b`.
fn disagreeing(a: &[f32], b: &[f32]) -> Vec<usize> {
    (0..a.len()).filter(|&p| (a[p] >= 0.0) != (b[p] >= 0.0)).collect()
}

/// Whether the node has a neighbour within one cell (Chebyshev, wrapping periodic axes) on the
/// other side of the zero level of `values`.
fn within_a_cell_of_zero_level(grid: &Grid, values: &[f32], node: usize) -> bool {
    let n = grid.ndim();
    let mut idx = vec![0usize; n];
    grid.unravel(node, &mut idx);
    let inside = values[node] >= 0.0;
    (0..3usize.pow(n as u32)).any(|c| {
        let mut other = vec![0usize; n];
        for k in 0..n {
            let off = (c / 3usize.pow(k as u32)) % 3;
            let len = grid.shape()[k] as isize;
            let t = idx[k] as isize + off as isize - 1;
            other[k] = if grid.axis(k).periodic {
                t.rem_euclid(len) as usize
            } else if (0..len).contains(&t) {
                t as usize
            } else {
                return false;
            };
        }
        (values[grid.ravel(&other)] >= 0.0) != inside
    })
}

/// On a 2-D grid of (x, v): every node whose sign disagrees with the exact set `inside` lies
/// within one cell of its boundary (exact membership changes across the node's neighbourhood of
/// one cell, sampled every 1/8 cell). Returns the share of nodes that disagree.
fn assert_within_a_cell_of_exact(name: &str, grid: &Grid, values: &[f32], inside: &dyn Fn(f64, f64) -> bool) -> f64 {
    let (ax, av) = (grid.axis(0), grid.axis(1));
    let mut wrong = 0usize;
    for i in 0..ax.points {
        for j in 0..av.points {
            let (x, v) = (ax.coord(i), av.coord(j));
            if (values[i * av.points + j] >= 0.0) == inside(x, v) {
                continue;
            }
            wrong += 1;
            let near_boundary = (0..=16).any(|a| {
                (0..=16).any(|b| {
                    let (xs, vs) =
                        (x + (a as f64 / 8.0 - 1.0) * ax.spacing(), v + (b as f64 / 8.0 - 1.0) * av.spacing());
                    inside(xs, vs) != inside(x, v)
                })
            });
            assert!(
                near_boundary,
                "{name}: the node ({x:.3}, {v:.3}) disagrees with the exact set more than a cell from it"
            );
        }
    }
    wrong as f64 / grid.len() as f64
}

// ---------------------------------------------------------------------------------------------
// The solve over modes.

#[test]
fn one_mode_is_the_ordinary_solve_bit_for_bit() {
    let grid = Grid::new(vec![axis(-3.0, 1.0, 41), axis(-1.0, 2.0, 31)], 1 << 20).unwrap();
    let brake = DoubleIntegrator::new(0.0, -1.0, 1.0);
    let l = grid.sample(|s| -s[0]);
    for acc in LEVELS {
        let cfg = config(acc, 3.0);
        let (alone, r1) = solve(&grid, &brake, &l, &l, &cfg, &mut |_| true).unwrap();
        let (over_one, r2) = over(&grid, &[&brake], &l, &cfg);
        assert_eq!(r1.steps, r2.steps);
        assert!(alone.iter().zip(&over_one).all(|(a, b)| a.to_bits() == b.to_bits()), "{acc:?}");
    }
    let err = solve_min_over(&grid, &[], &l, &l, &config(Accuracy::High, 1.0), &mut |_| true).unwrap_err();
    assert!(err.to_string().contains("at least one"), "{err}");
}

#[test]
fn the_same_drift_with_nested_control_boxes_gives_the_weaker_modes_kernel() {
    // A car that turns at up to 1 rad/s, or at up to 0.4 rad/s, must stay out of a disk.
    let grid = Grid::new(
        vec![axis(-3.0, 3.0, 41), axis(-3.0, 3.0, 41), Axis { lo: -PI, hi: PI, points: 32, periodic: true }],
        1 << 20,
    )
    .unwrap();
    let strong = Car { v: 1.0, lo: [-1.0], hi: [1.0] };
    let weak = Car { v: 1.0, lo: [-0.4], hi: [0.4] };
    let l = grid.sample(|s| (s[0] * s[0] + s[1] * s[1]).sqrt() - 1.0);
    let cfg = config(Accuracy::High, 3.0);
    let (weak_kernel, _) = solve(&grid, &weak, &l, &l, &cfg, &mut |_| true).unwrap();
    let (strong_kernel, _) = solve(&grid, &strong, &l, &l, &cfg, &mut |_| true).unwrap();
    for order in [[&strong as &dyn ControlAffine, &weak], [&weak, &strong]] {
        let (global, report) = over(&grid, &order, &l, &cfg);
        let wrong = disagreeing(&global, &weak_kernel);
        println!(
            "nested boxes: {} of {} nodes disagree with the weaker mode's kernel ({} steps)",
            wrong.len(),
            grid.len(),
            report.steps
        );
        assert!((wrong.len() as f64) < 0.01 * grid.len() as f64);
        for &p in &wrong {
            assert!(within_a_cell_of_zero_level(&grid, &weak_kernel, p), "node {p} is more than a cell off");
        }
        // The stronger mode alone keeps far more; the global set does not.
        let count = |v: &[f32]| v.iter().filter(|x| **x >= 0.0).count();
        let extra = count(&strong_kernel) - count(&weak_kernel);
        assert!(extra > grid.len() / 50, "the two kernels must differ for this test to mean anything");
        assert!(count(&global) <= count(&weak_kernel) + wrong.len());
    }
}

#[test]
fn two_brakes_give_the_weaker_brakes_closed_form_within_a_cell() {
    // x_w - x - v^2 / (2 a2) >= 0 for v >= 0 (and x <= x_w for v < 0), a1 = 1 > a2 = 0.5.
    let (a1, a2, xw) = (1.0, 0.5, 0.0);
    let grid = Grid::new(vec![axis(-4.0, 1.0, 81), axis(-1.0, 2.0, 61)], 1 << 20).unwrap();
    let l = grid.sample(|s| xw - s[0]);
    let (m1, m2) = (DoubleIntegrator::new(0.0, -a1, a1), DoubleIntegrator::new(0.0, -a2, a2));
    let exact = |x: f64, v: f64| if v >= 0.0 { xw - x - v * v / (2.0 * a2) >= 0.0 } else { x <= xw };
    for acc in LEVELS {
        let (b, _) = over(&grid, &[&m1, &m2], &l, &config(acc, 5.0));
        let share = assert_within_a_cell_of_exact(&format!("two brakes {acc:?}"), &grid, &b, &exact);
        println!("two brakes {acc:?}: {:.3}% of nodes disagree, each within a cell", 100.0 * share);
    }
}

#[test]
fn a_push_that_helps_one_direction_takes_each_directions_weaker_mode() {
    // In a corridor [-1, 1]: mode A brakes with 1 either way; mode B is pushed back by 0.3, so it
    // brakes a rightward motion with 1.3 but a leftward one with 0.7. The worst of both: 1 when
    // moving right, 0.7 when moving left, a set that neither mode's kernel is.
    let (lo, hi) = (-1.0, 1.0);
    let grid = Grid::new(vec![axis(-1.5, 1.5, 61), axis(-1.6, 1.6, 65)], 1 << 20).unwrap();
    let l = grid.sample(|s| (hi - s[0]).min(s[0] - lo));
    let a = DoubleIntegrator::new(0.0, -1.0, 1.0);
    let b = DoubleIntegrator::new(-0.3, -1.0, 1.0);
    let exact = |x: f64, v: f64| {
        (lo..=hi).contains(&x) && if v >= 0.0 { x + v * v / (2.0 * 1.0) <= hi } else { x - v * v / (2.0 * 0.7) >= lo }
    };
    let cfg = config(Accuracy::High, 4.0);
    let (global, _) = over(&grid, &[&a, &b], &l, &cfg);
    let share = assert_within_a_cell_of_exact("push", &grid, &global, &exact);
    println!("push: {:.3}% of nodes disagree, each within a cell", 100.0 * share);
    // Each mode alone keeps states the global set must not.
    for (name, mode) in [("A", &a), ("B", &b)] {
        let (alone, _) = solve(&grid, mode, &l, &l, &cfg, &mut |_| true).unwrap();
        let only_alone = (0..grid.len()).filter(|&p| alone[p] >= 0.0 && global[p] < 0.0).count();
        assert!(only_alone > 20, "mode {name}'s kernel should be larger than the global set ({only_alone})");
    }
}

// ---------------------------------------------------------------------------------------------
// The grid `global` of a synthesis.

/// The double integrator braking before a wall as a spec: `modes` lists each mode's brake.
fn brakes_spec(brakes: &[f64], global_cbf: serde_json::Value) -> String {
    let modes: Vec<serde_json::Value> = brakes
        .iter()
        .enumerate()
        .map(|(q, a)| {
            serde_json::json!({
                "name": format!("m{q}"), "f": ["v", "0"], "g": [["0"], ["1"]],
                "u_min": [-a], "u_max": [*a], "cbf": "-x", "constraint": "-x", "refine_cbf": true,
            })
        })
        .collect();
    serde_json::json!({
        "name": "brakes", "states": ["x", "v"], "controls": ["u"], "modes": modes,
        "global_cbf": global_cbf,
        "grid": {"lo": [-3.0, -1.0], "hi": [1.0, 2.0], "points": [41, 31]},
        "solver": {"accuracy": "high", "horizon": 3.0},
    })
    .to_string()
}

#[test]
fn one_modes_global_cbf_is_its_refined_constraint_bit_for_bit() {
    let aut = Automaton::from_json(brakes_spec(&[1.0], serde_json::json!({"refine": true})).as_bytes()).unwrap();
    let syn = synthesize(&aut, &|_| {}, &AtomicBool::new(false)).unwrap();
    let global = syn.global.as_ref().expect("the grid `global`");
    // The refinement of the mode's constraint, started from it: the ordinary solve (tightened
    // constraint, control reserve), bit for bit.
    let mode = &aut.modes[0];
    let constraint = mode.constraint.as_ref().unwrap();
    let l = tighten::tightened(&aut.grid, constraint, &aut.grid.sample(|x| constraint.eval(x)));
    let dynamics = reserve::Reserved::new(mode, reserve::RESERVE);
    let (refined, _) = solve(&aut.grid, &dynamics, &l, &l, &aut.solver, &mut |_| true).unwrap();
    // The repair (certifying the grid in the mode's filter) then lowers a few nodes of its zero
    // level to just below zero, and changes nothing else.
    let report = syn.report.global.as_ref().expect("report.global");
    let changed: Vec<usize> = (0..global.len()).filter(|&p| global[p].to_bits() != refined[p].to_bits()).collect();
    assert_eq!(changed.len(), report.repair.nodes_lowered, "{:?}", report.repair);
    assert!(changed.iter().all(|&p| refined[p] >= 0.0 && global[p] < 0.0 && global[p] > -1e-3));
    // The mode's local CBF starts from its `cbf` (here the constraint untightened) and keeps the
    // same set.
    let local = &syn.modes[0].local;
    assert_eq!(disagreeing(global, local), Vec::<usize>::new());
    assert_eq!(report.safe.count, global.iter().filter(|v| **v >= 0.0).count());
    let refinement = syn.report.modes[0].refinement.as_ref().unwrap();
    assert_eq!((report.solve.steps, &report.solve.stop), (refinement.steps, &refinement.stop));
}

#[test]
fn a_synthesis_computes_the_global_cbf_only_when_asked_and_reports_it() {
    let asked = Automaton::from_json(brakes_spec(&[1.0, 0.5], serde_json::json!({"refine": true})).as_bytes()).unwrap();
    let stages = std::sync::Mutex::new(std::collections::BTreeSet::new());
    let syn = synthesize(
        &asked,
        &|p| {
            stages.lock().unwrap().insert(p.stage.clone());
        },
        &AtomicBool::new(false),
    )
    .unwrap();
    assert!(stages.lock().unwrap().contains("global"), "progress names the global solve: {stages:?}");
    let global = syn.global.as_ref().unwrap();
    // The weaker brake's kernel: the second mode's refined constraint, within a cell.
    for p in disagreeing(global, &syn.modes[1].local) {
        assert!(within_a_cell_of_zero_level(&asked.grid, &syn.modes[1].local, p));
    }
    let names: Vec<String> = syn.named_grids(&asked).iter().map(|(k, _)| k.file_stem()).collect();
    assert_eq!(names.last().map(String::as_str), Some("global"));
    let r = syn.report.global.as_ref().unwrap();
    assert!(r.safe.count > 0 && r.safe.fraction < 1.0);
    let json = serde_json::to_value(&syn.report).unwrap();
    assert_eq!(json["global"]["safe"]["count"], r.safe.count);
    assert!(json["global"]["solve"]["stop"].is_string());
    assert!(json["global"]["repair"]["settled"].is_boolean() && json["global"]["repair"]["nodes_lowered"].is_u64());

    let given = Automaton::from_json(brakes_spec(&[1.0, 0.5], serde_json::json!("-x")).as_bytes()).unwrap();
    let syn = synthesize(&given, &|_| {}, &AtomicBool::new(false)).unwrap();
    assert!(syn.global.is_none() && syn.report.global.is_none());
    assert!(serde_json::to_value(&syn.report).unwrap().get("global").is_none());
}

#[test]
fn cbf_global_filters_with_the_computed_grid_and_the_current_modes_dynamics() {
    use hycbf::filter::{CbfChoice, FilterOutput, Query, SafetyFilter};
    let aut = Automaton::from_json(brakes_spec(&[1.0, 0.5], serde_json::json!({"refine": true})).as_bytes()).unwrap();
    let syn = synthesize(&aut, &|_| {}, &AtomicBool::new(false)).unwrap();
    let f = SafetyFilter::new(aut, &syn);
    assert!(f.has_global());
    let mut out = FilterOutput::with_controls(1);
    // Moving at 1 m/s towards the wall 1.5 m away, asking to speed up: the weaker brake needs
    // 1 m to stop, so the filter brakes in either mode, within that mode's box.
    for (mode, brake) in [(0usize, 1.0), (1, 0.5)] {
        let q = Query { mode, state: &[-1.5, 1.0], u_nom: &[1.0], next: None, choice: CbfChoice::Global };
        f.filter(&q, &mut out).unwrap();
        assert_eq!(f.barrier_name(out.constraints[0].barrier), "global");
        assert!(out.u[0] < 1.0 && out.u[0] >= -brake - 1e-9, "mode {mode}: {:?}", out.u);
        // The grid's value there, and the CBF condition met with the mode's own box.
        let c = &out.constraints[0];
        assert!(c.h > 0.0 && c.h < 1.0, "h = {}", c.h);
        assert!(c.slack >= -1e-9, "the CBF condition holds at the returned u: {c:?}");
    }
}

#[test]
fn figures_accept_the_grid_name_global_only_where_it_is_computed() {
    use hycbf::figures::{grid_names, parse_grid_name, resolve_plot, slice_figure, synthesis_grid, FigureQuery};
    use hycbf::synthesis::{GridKey, GridKind};
    let aut = Automaton::from_json(brakes_spec(&[1.0, 0.5], serde_json::json!({"refine": true})).as_bytes()).unwrap();
    assert_eq!(grid_names(&aut).last().map(String::as_str), Some("global"));
    assert_eq!(parse_grid_name(&aut, "global"), Ok(GridKey::automaton(GridKind::Global)));
    let syn = synthesize(&aut, &|_| {}, &AtomicBool::new(false)).unwrap();
    let q = FigureQuery { grids: Some("global,m1.safe".into()), ..FigureQuery::default() };
    let plan = resolve_plot(&aut, &q).unwrap();
    let values: Vec<&[f32]> = plan.grids.iter().map(|k| synthesis_grid(&aut, &syn, k).unwrap()).collect();
    let svg = slice_figure(&aut, &plan, &values).unwrap();
    assert!(svg.contains("\nglobal\n") && svg.contains("\nm1.safe\n"), "the legend names both grids");

    let given = Automaton::from_json(brakes_spec(&[1.0, 0.5], serde_json::json!("-x")).as_bytes()).unwrap();
    assert!(!grid_names(&given).iter().any(|n| n == "global"));
    let e = parse_grid_name(&given, "global").unwrap_err();
    assert!(e.contains("refine") && e.contains("m0.safe"), "{e}");
}
