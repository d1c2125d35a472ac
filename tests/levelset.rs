//! The level-set solver against analytic viability kernels, the hj_reachability reference grids of
//! the ACC example, and its error and edge cases.

use std::path::PathBuf;

use hycbf::grid::*;
use hycbf::levelset::*;

const LEVELS: [Accuracy; 4] = [Accuracy::Low, Accuracy::Medium, Accuracy::High, Accuracy::VeryHigh];

fn axis(lo: f64, hi: f64, points: usize) -> Axis {
    Axis { lo, hi, points, periodic: false }
}

fn config(accuracy: Accuracy, horizon: f64) -> SolverConfig {
    SolverConfig { accuracy, cfl: 0.75, horizon, tolerance: 1e-3, stop_on_convergence: false }
}

fn run(
    grid: &Grid,
    dyn_: &dyn ControlAffine,
    initial: &[f32],
    target: &[f32],
    cfg: &SolverConfig,
) -> (Vec<f32>, SolveReport) {
    solve(grid, dyn_, initial, target, cfg, &mut |_| true).expect("solve")
}

// ---------------------------------------------------------------------------------------------
// Dynamics used below.

/// `x' = v, v' = u`, `|u| <= a`.
struct DoubleIntegrator {
    lo: [f64; 1],
    hi: [f64; 1],
}

impl DoubleIntegrator {
    fn new(a: f64) -> Self {
        DoubleIntegrator { lo: [-a], hi: [a] }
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
        f[1] = 0.0;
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

/// The ACC dynamics of `tests/data/acc/spec.json`, dry mode.
struct Acc {
    lo: [f64; 1],
    hi: [f64; 1],
}

const ACC_M: f64 = 1650.0;
const ACC_G: f64 = 9.81;
const ACC_V0: f64 = 14.0;
const ACC_TH: f64 = 1.8;
const ACC_CD: f64 = 0.3;
const ACC_CI: f64 = 0.1;

impl Acc {
    fn dry() -> Acc {
        Acc { lo: [-ACC_CD * ACC_M * ACC_G], hi: [ACC_CD * ACC_M * ACC_G] }
    }
}

impl ControlAffine for Acc {
    fn n_states(&self) -> usize {
        3
    }
    fn n_controls(&self) -> usize {
        1
    }
    fn eval(&self, x: &[f64], f: &mut [f64], g: &mut [f64]) {
        let v = x[1];
        f[0] = v;
        f[1] = -(0.3 + 15.0 * v + 0.75 * v * v) / ACC_M;
        f[2] = ACC_V0 - v;
        g[0] = 0.0;
        g[1] = 1.0 / ACC_M;
        g[2] = 0.0;
    }
    fn u_min(&self) -> &[f64] {
        &self.lo
    }
    fn u_max(&self) -> &[f64] {
        &self.hi
    }
}

/// `x_i' = c_i + u_k` per axis, with control `k = control[i]` (none when `None`).
struct Drift {
    c: Vec<f64>,
    control: Vec<Option<usize>>,
    lo: Vec<f64>,
    hi: Vec<f64>,
}

impl ControlAffine for Drift {
    fn n_states(&self) -> usize {
        self.c.len()
    }
    fn n_controls(&self) -> usize {
        self.lo.len()
    }
    fn eval(&self, _x: &[f64], f: &mut [f64], g: &mut [f64]) {
        let m = self.lo.len();
        for i in 0..self.c.len() {
            f[i] = self.c[i];
            for j in 0..m {
                g[i * m + j] = if self.control[i] == Some(j) { 1.0 } else { 0.0 };
            }
        }
    }
    fn u_min(&self) -> &[f64] {
        &self.lo
    }
    fn u_max(&self) -> &[f64] {
        &self.hi
    }
}

/// `x_i' = -x_i + u` on every axis, one shared control.
struct Contracting {
    n: usize,
    lo: [f64; 1],
    hi: [f64; 1],
}

impl ControlAffine for Contracting {
    fn n_states(&self) -> usize {
        self.n
    }
    fn n_controls(&self) -> usize {
        1
    }
    fn eval(&self, x: &[f64], f: &mut [f64], g: &mut [f64]) {
        for i in 0..self.n {
            f[i] = -x[i];
            g[i] = 1.0;
        }
    }
    fn u_min(&self) -> &[f64] {
        &self.lo
    }
    fn u_max(&self) -> &[f64] {
        &self.hi
    }
}

// ---------------------------------------------------------------------------------------------
// Comparing zero levels.

/// How a computed 2-D zero level compares with an exact boundary `x = boundary(v)` (inside: left
/// of it).
struct Versus {
    /// Fraction of nodes whose sign disagrees with the exact set.
    mismatched: f64,
    /// Largest distance, in cells, from a disagreeing node to the exact boundary.
    worst_cells: f64,
    /// Mean distance along x, in state units, between the computed zero crossings (interpolated
    /// linearly between nodes) and the exact boundary, over the rows that cross it.
    mean_offset: f64,
}

fn compare_with_exact(grid: &Grid, values: &[f32], boundary: &dyn Fn(f64) -> f64) -> Versus {
    let (ax, av) = (grid.axis(0), grid.axis(1));
    let (nx, nv) = (ax.points, av.points);
    // The exact boundary, sampled every 1/64 cell of v, in cell units.
    let samples: Vec<(f64, f64)> = (0..=(nv - 1) * 64)
        .map(|k| {
            let jv = k as f64 / 64.0;
            ((boundary(av.lo + jv * av.spacing()) - ax.lo) / ax.spacing(), jv)
        })
        .collect();
    let mut wrong = 0usize;
    let mut worst = 0f64;
    for i in 0..nx {
        for j in 0..nv {
            let exact = ax.coord(i) <= boundary(av.coord(j));
            if (values[i * nv + j] >= 0.0) != exact {
                wrong += 1;
                let d = samples
                    .iter()
                    .map(|&(bi, bj)| ((bi - i as f64).powi(2) + (bj - j as f64).powi(2)).sqrt())
                    .fold(f64::INFINITY, f64::min);
                worst = worst.max(d);
            }
        }
    }
    let (mut sum, mut rows) = (0f64, 0usize);
    for j in 0..nv {
        let xb = boundary(av.coord(j));
        let mut best = f64::INFINITY;
        for i in 0..nx - 1 {
            let (b0, b1) = (values[i * nv + j] as f64, values[(i + 1) * nv + j] as f64);
            if (b0 >= 0.0) != (b1 >= 0.0) {
                let x = ax.coord(i) + ax.spacing() * b0 / (b0 - b1);
                best = best.min((x - xb).abs());
            }
        }
        if best.is_finite() {
            sum += best;
            rows += 1;
        }
    }
    assert!(rows > nv / 2, "the computed zero level crosses only {rows} of {nv} rows");
    Versus { mismatched: wrong as f64 / (nx * nv) as f64, worst_cells: worst, mean_offset: sum / rows as f64 }
}

/// Solves a case on 61^2 and 121^2 nodes at every accuracy and checks the zero level against the
/// exact one: within 2 cells everywhere, and closer on the finer grid.
fn check_against_exact(name: &str, case: &dyn Fn(usize, Accuracy) -> Versus) {
    for acc in LEVELS {
        let coarse = case(61, acc);
        let fine = case(121, acc);
        println!(
            "{name} {acc:?}: 61^2 mismatched {:.3}% (max {:.2} cells), mean offset {:.2e}; \
             121^2 {:.3}% (max {:.2} cells), mean offset {:.2e}",
            100.0 * coarse.mismatched,
            coarse.worst_cells,
            coarse.mean_offset,
            100.0 * fine.mismatched,
            fine.worst_cells,
            fine.mean_offset
        );
        assert!(coarse.worst_cells < 2.0 && fine.worst_cells < 2.0, "{name} {acc:?}: zero level more than 2 cells off");
        assert!(
            fine.mean_offset < coarse.mean_offset,
            "{name} {acc:?}: refinement did not bring the zero level closer"
        );
    }
}

/// Like `bench/gridcmp.py`: sign agreement overall and within 3 cells of the
/// reference zero level, the largest distance in cells from a disagreeing point to that level,
/// and the largest value difference within those 3 cells.
struct Agreement {
    overall: f64,
    near: f64,
    worst_cells: f64,
    max_diff_near: f32,
}

fn compare_with_reference(shape: &[usize], reference: &[f32], cand: &[f32]) -> Agreement {
    let n = shape.len();
    let mut strides = vec![1usize; n];
    for k in (0..n - 1).rev() {
        strides[k] = strides[k + 1] * shape[k + 1];
    }
    let len = reference.len();
    let index = |p: usize| -> Vec<usize> { (0..n).map(|k| (p / strides[k]) % shape[k]).collect() };
    // The reference zero level: points whose sign differs from a face neighbour.
    let mut edges: Vec<Vec<usize>> = Vec::new();
    for p in 0..len {
        let idx = index(p);
        let s = reference[p] >= 0.0;
        let differs = (0..n).any(|k| {
            (idx[k] > 0 && (reference[p - strides[k]] >= 0.0) != s)
                || (idx[k] + 1 < shape[k] && (reference[p + strides[k]] >= 0.0) != s)
        });
        if differs {
            edges.push(idx);
        }
    }
    assert!(!edges.is_empty());
    // Points within Euclidean distance 3 of an edge point.
    let mut near = vec![false; len];
    let offsets: Vec<Vec<isize>> = (0..7usize.pow(n as u32))
        .map(|c| (0..n).map(|k| ((c / 7usize.pow(k as u32)) % 7) as isize - 3).collect::<Vec<_>>())
        .filter(|o| o.iter().map(|x| x * x).sum::<isize>() <= 9)
        .collect();
    for e in &edges {
        for o in &offsets {
            let mut p = 0usize;
            let mut ok = true;
            for k in 0..n {
                let t = e[k] as isize + o[k];
                if t < 0 || t >= shape[k] as isize {
                    ok = false;
                    break;
                }
                p += t as usize * strides[k];
            }
            if ok {
                near[p] = true;
            }
        }
    }
    let (mut dis, mut dis_near, mut n_near, mut worst, mut max_diff_near) = (0usize, 0usize, 0usize, 0f64, 0f32);
    for p in 0..len {
        let d = (reference[p] >= 0.0) != (cand[p] >= 0.0);
        n_near += usize::from(near[p]);
        if near[p] {
            max_diff_near = max_diff_near.max((reference[p] - cand[p]).abs());
        }
        if d {
            dis += 1;
            dis_near += usize::from(near[p]);
            let idx = index(p);
            let dist = edges
                .iter()
                .map(|e| e.iter().zip(&idx).map(|(&a, &b)| (a as f64 - b as f64).powi(2)).sum::<f64>())
                .fold(f64::INFINITY, f64::min)
                .sqrt();
            worst = worst.max(dist);
        }
    }
    Agreement {
        overall: 1.0 - dis as f64 / len as f64,
        near: 1.0 - dis_near as f64 / n_near as f64,
        worst_cells: worst,
        max_diff_near,
    }
}

// ---------------------------------------------------------------------------------------------
// 1. Analytic double integrators.

/// Wall at 0, brake 1: the kernel of `x <= 0` is `x <= -v^2/2` for `v >= 0` and `x <= 0` below.
fn double_integrator_wall(points: usize, accuracy: Accuracy) -> Versus {
    let (a, xw) = (1.0, 0.0);
    let grid = Grid::new(vec![axis(-3.0, 1.0, points), axis(-1.0, 2.0, points)], 1 << 20).unwrap();
    let l = grid.sample(|s| xw - s[0]);
    let (b, report) = run(&grid, &DoubleIntegrator::new(a), &l, &l, &config(accuracy, 4.0));
    assert_eq!(report.stop, StopReason::HorizonReached);
    assert!((report.time_reached - 4.0).abs() < 1e-12);
    compare_with_exact(&grid, &b, &|v| if v >= 0.0 { xw - v * v / (2.0 * a) } else { xw })
}

#[test]
fn double_integrator_wall_matches_the_exact_kernel_at_every_accuracy() {
    check_against_exact("wall", &double_integrator_wall);
}

/// Wall at 0, brake 1 before x_s = -1 and 0.5 after it (the ice). Refined set for v >= 0:
/// `v^2 <= min(2a(x_w - x), 2a(x_s - x) + 2a'(x_w - x_s))` before x_s, `v^2 <= 2a'(x_w - x)` after;
/// for -1 <= v < 0 it is `{l >= 0}`, which is `x <= x_w - v^2/(2a')`.
fn double_integrator_switch(points: usize, accuracy: Accuracy) -> Versus {
    let (a, a2, xw, xs) = (1.0, 0.5, 0.0, -1.0);
    let grid = Grid::new(vec![axis(-4.0, 1.0, points), axis(-1.0, 2.0, points)], 1 << 20).unwrap();
    let h_q = |x: f64, v: f64| xw - x - v * v / (2.0 * a);
    let h_q2 = |x: f64, v: f64| xw - x - v * v / (2.0 * a2);
    let l_of = |x: f64, v: f64| h_q(x, v).min((-(x - xs)).max(h_q2(x, v)));
    let l = grid.sample(|s| l_of(s[0], s[1]));
    let initial = grid.sample(|s| h_q(s[0], s[1]).min(l_of(s[0], s[1])));
    let (b, _) = run(&grid, &DoubleIntegrator::new(a), &initial, &l, &config(accuracy, 5.0));
    let at_switch = 2.0 * a2 * (xw - xs);
    let boundary = |v: f64| {
        if v * v <= at_switch {
            xw - v * v / (2.0 * a2)
        } else {
            xs - (v * v - at_switch) / (2.0 * a)
        }
    };
    // The exact set, written as the formula of docs/method.md ("Checking the work"), agrees with
    // `x <= boundary(v)` for v >= 0.
    for (x, v) in [(-3.5, 1.9), (-2.0, 1.5), (-1.5, 1.2), (-0.5, 0.6), (-0.2, 0.5)] {
        let formula = if x < xs {
            v * v <= (2.0 * a * (xw - x)).min(2.0 * a * (xs - x) + 2.0 * a2 * (xw - xs))
        } else {
            v * v <= 2.0 * a2 * (xw - x)
        };
        assert_eq!(formula, x <= boundary(v), "({x}, {v})");
    }
    compare_with_exact(&grid, &b, &boundary)
}

#[test]
fn double_integrator_with_a_weaker_brake_matches_the_refined_set_at_every_accuracy() {
    check_against_exact("switch", &double_integrator_switch);
}

// ---------------------------------------------------------------------------------------------
// 2. The ACC reference of hj_reachability.

/// The vendored reference data (`tests/data/README.md` says how it was computed). It is part of
/// the repository: a missing file fails the test, it never skips it.
fn reference_grid(relative: &str) -> ValueGrid {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/data/acc").join(relative);
    ValueGrid::read_npy(&path)
        .unwrap_or_else(|e| panic!("reference grid: {e}; it belongs to the repository (tests/data/README.md)"))
}

fn acc_problem(points: [usize; 3]) -> (Grid, Vec<f32>) {
    let grid = Grid::new(
        vec![axis(-20.0, 120.0, points[0]), axis(10.0, 40.0, points[1]), axis(0.0, 100.0, points[2])],
        1 << 26,
    )
    .unwrap();
    let h = |s: &[f64], c: f64| s[2] - ACC_TH * s[1] - (ACC_V0 - s[1]).powi(2) / (2.0 * c * ACC_G);
    let l = grid.sample(|s| h(s, ACC_CD).min((-(s[0] - 100.0)).max(h(s, ACC_CI))));
    (grid, l)
}

fn acc_against_reference(points: [usize; 3], reference: &str) -> (Vec<f32>, SolveReport) {
    let (grid, l) = acc_problem(points);
    let cfg = SolverConfig {
        accuracy: Accuracy::Medium,
        cfl: 0.75,
        horizon: 20.0,
        tolerance: 1e-3,
        stop_on_convergence: false,
    };
    let mut calls = 0usize;
    let (b, report) = solve(&grid, &Acc::dry(), &l, &l, &cfg, &mut |_| {
        calls += 1;
        true
    })
    .expect("ACC solve");
    let reference = reference_grid(reference);
    assert_eq!(reference.shape, grid.shape());
    let a = compare_with_reference(grid.shape(), &reference.values, &b);
    let max_abs = reference.values.iter().zip(&b).map(|(r, c)| (r - c).abs()).fold(0f32, f32::max);
    println!(
        "ACC {points:?}: steps {} dt {:.6} residual {:?} sign changes {:?} | sign agreement {:.5}, near (3 cells) {:.5}, \
         max disagreement {:.3} cells, max |B - B_hj| {max_abs:.4} (within 3 cells {:.4}) | {:.2} s",
        report.steps,
        report.dt,
        report.residual,
        report.sign_changes_last_second,
        a.overall,
        a.near,
        a.worst_cells,
        a.max_diff_near,
        report.seconds
    );
    assert_eq!(report.stop, StopReason::HorizonReached);
    assert_eq!(calls, report.steps + 1, "progress is reported before the first step and after every step");
    assert!(a.near >= 0.97, "sign agreement near the zero level {} < 0.97", a.near);
    assert!(a.worst_cells <= 2.0, "zero level {} cells from the reference's", a.worst_cells);
    // Set HYCBF_ACC_OUT_DIR to keep the grids (for bench/gridcmp.py).
    if let Ok(dir) = std::env::var("HYCBF_ACC_OUT_DIR") {
        let name = format!("acc_{}x{}x{}.refined.npy", points[0], points[1], points[2]);
        ValueGrid::new(grid.shape().to_vec(), b.clone()).write_npy(&PathBuf::from(dir).join(name)).unwrap();
    }
    (b, report)
}

#[test]
fn acc_refined_grid_agrees_with_hj_reachability() {
    let (_, report) = acc_against_reference([36, 51, 51], "hj_36x51x51/dry-ice.refined.npy");
    // hj_reachability took 793 steps of 0.02523 s without output frames.
    assert!((report.steps as i64 - 793).abs() <= 1, "steps {}", report.steps);
    assert!((report.dt - 0.025232572).abs() < 1e-6, "dt {}", report.dt);
    assert_eq!(report.rk_stages, 2);
}

#[test]
#[ignore = "about 5 s in release, a minute in the test profile"]
fn acc_fine_refined_grid_agrees_with_hj_reachability() {
    let (_, report) = acc_against_reference([71, 61, 61], "hj_71x61x61/dry-ice.refined.npy");
    assert!((report.steps as i64 - 1165).abs() <= 1, "steps {}", report.steps);
}

/// Release-build timing: `cargo test --release --test levelset -- --ignored --nocapture speed`.
#[test]
#[ignore = "timing, run in release"]
fn speed_acc_medium() {
    for points in [[36, 51, 51], [71, 101, 101]] {
        let (grid, l) = acc_problem(points);
        let cfg = config(Accuracy::Medium, 20.0);
        let mut best = f64::INFINITY;
        let mut steps = 0;
        for _ in 0..3 {
            let (_, r) = run(&grid, &Acc::dry(), &l, &l, &cfg);
            best = best.min(r.seconds);
            steps = r.steps;
        }
        let ns = best * 1e9 / (grid.len() * steps * 2) as f64;
        println!("ACC {points:?} medium: {steps} steps, {best:.3} s, {ns:.2} ns/point/stage");
    }
}

// ---------------------------------------------------------------------------------------------
// 3. Periodic axes, cancellation, bad input, convergence.

#[test]
fn a_set_advected_once_around_a_periodic_axis_keeps_its_shape() {
    use std::f64::consts::PI;
    let grid =
        Grid::new(vec![Axis { lo: 0.0, hi: 2.0 * PI, points: 64, periodic: true }, axis(-1.0, 1.0, 33)], 1 << 20)
            .unwrap();
    // A blob that straddles the seam at theta = 0.
    let b0 = grid.sample(|s| (s[0] - 0.3).cos() - 0.5 - s[1] * s[1]);
    let far = vec![1e6f32; grid.len()];
    let dynamics = Drift { c: vec![1.0, 0.0], control: vec![None, None], lo: vec![], hi: vec![] };
    // Half a turn: B(theta) = B0(theta + pi).
    let (half, _) = run(&grid, &dynamics, &b0, &far, &config(Accuracy::High, PI));
    let shifted = grid.sample(|s| (s[0] + PI - 0.3).cos() - 0.5 - s[1] * s[1]);
    let err_half = half.iter().zip(&shifted).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max);
    // A full turn: back to B0.
    let (full, report) = run(&grid, &dynamics, &b0, &far, &config(Accuracy::High, 2.0 * PI));
    let err_full = full.iter().zip(&b0).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max);
    let (full5, _) = run(&grid, &dynamics, &b0, &far, &config(Accuracy::VeryHigh, 2.0 * PI));
    let err_full5 = full5.iter().zip(&b0).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max);
    println!(
        "periodic: WENO3 half turn max err {err_half:.2e}, full turn {err_full:.2e} ({} steps); WENO5 full turn {err_full5:.2e}",
        report.steps
    );
    assert!(err_half < 0.01 && err_full < 0.02, "{err_half} {err_full}");
    assert!(err_full5 < err_full / 2.0, "WENO5 {err_full5} is not more accurate than WENO3 {err_full}");
    for (p, (&a, &b)) in full.iter().zip(&b0).enumerate() {
        if b.abs() > 0.02 {
            assert_eq!(a >= 0.0, b >= 0.0, "sign changed at {p}");
        }
    }
}

#[test]
fn returning_false_from_progress_cancels() {
    let grid = Grid::new(vec![axis(-3.0, 1.0, 31), axis(-1.0, 2.0, 31)], 1 << 20).unwrap();
    let l = grid.sample(|s| -s[0]);
    let mut seen = Vec::new();
    let result = solve(&grid, &DoubleIntegrator::new(1.0), &l, &l, &config(Accuracy::Medium, 4.0), &mut |p| {
        seen.push(p.step);
        p.step < 3
    });
    assert!(matches!(result, Err(SolveError::Cancelled)), "{result:?}");
    assert_eq!(seen, vec![0, 1, 2, 3]);
}

/// The double integrator whose f (or g) is NaN wherever `x > 0.5`.
struct Broken {
    in_g: bool,
    lo: [f64; 1],
    hi: [f64; 1],
}

impl ControlAffine for Broken {
    fn n_states(&self) -> usize {
        2
    }
    fn n_controls(&self) -> usize {
        1
    }
    fn eval(&self, x: &[f64], f: &mut [f64], g: &mut [f64]) {
        let bad = if x[0] > 0.5 { f64::NAN } else { 0.0 };
        f[0] = x[1];
        f[1] = if self.in_g { 0.0 } else { bad };
        g[0] = 0.0;
        g[1] = 1.0 + if self.in_g { bad } else { 0.0 };
    }
    fn u_min(&self) -> &[f64] {
        &self.lo
    }
    fn u_max(&self) -> &[f64] {
        &self.hi
    }
}

#[test]
fn non_finite_dynamics_and_values_are_errors_with_the_first_bad_point() {
    let grid = Grid::new(vec![axis(-1.0, 1.0, 21), axis(-1.0, 1.0, 11)], 1 << 20).unwrap();
    let l = grid.sample(|s| -s[0]);
    // The first node with x > 0.5 is x index 16 (x = 0.6), v index 0.
    let first = 16 * 11;
    for (in_g, what) in [(false, "f"), (true, "g")] {
        let broken = Broken { in_g, lo: [-1.0], hi: [1.0] };
        match solve(&grid, &broken, &l, &l, &config(Accuracy::Medium, 1.0), &mut |_| true) {
            Err(SolveError::NonFiniteDynamics { point, what: w }) => assert_eq!((point, w), (first, what)),
            other => panic!("expected NonFiniteDynamics, got {other:?}"),
        }
    }
    let ok = DoubleIntegrator::new(1.0);
    let mut bad = l.clone();
    bad[37] = f32::INFINITY;
    bad[90] = f32::NAN;
    match solve(&grid, &ok, &bad, &l, &config(Accuracy::Medium, 1.0), &mut |_| true) {
        Err(SolveError::NonFiniteValue { point: 37, which: "initial" }) => {}
        other => panic!("expected NonFiniteValue, got {other:?}"),
    }
    match solve(&grid, &ok, &l, &bad, &config(Accuracy::Medium, 1.0), &mut |_| true) {
        Err(SolveError::NonFiniteValue { point: 37, which: "target" }) => {}
        other => panic!("expected NonFiniteValue, got {other:?}"),
    }
}

#[test]
fn bad_settings_and_shapes_are_errors() {
    let grid = Grid::new(vec![axis(-1.0, 1.0, 21), axis(-1.0, 1.0, 11)], 1 << 20).unwrap();
    let l = grid.sample(|s| -s[0]);
    let ok = DoubleIntegrator::new(1.0);
    let base = config(Accuracy::Medium, 1.0);
    for cfg in [
        SolverConfig { cfl: 0.0, ..base.clone() },
        SolverConfig { cfl: f64::NAN, ..base.clone() },
        SolverConfig { cfl: 1.5, ..base.clone() },
        SolverConfig { horizon: -1.0, ..base.clone() },
        SolverConfig { horizon: f64::INFINITY, ..base.clone() },
        SolverConfig { tolerance: -1.0, ..base.clone() },
    ] {
        let r = solve(&grid, &ok, &l, &l, &cfg, &mut |_| true);
        assert!(matches!(r, Err(SolveError::Config(_))), "{cfg:?}: {r:?}");
    }
    let r = solve(&grid, &ok, &l[1..], &l, &base, &mut |_| true);
    assert!(matches!(r, Err(SolveError::Shape { expected: 231, found: 230, .. })), "{r:?}");
    let three = Grid::new(vec![axis(-1.0, 1.0, 5); 3], 1 << 20).unwrap();
    let l3 = three.sample(|s| s[0]);
    let r = solve(&three, &ok, &l3, &l3, &base, &mut |_| true);
    assert!(matches!(r, Err(SolveError::Shape { expected: 3, found: 2, .. })), "{r:?}");
    let inverted = DoubleIntegrator { lo: [1.0], hi: [-1.0] };
    let r = solve(&grid, &inverted, &l, &l, &base, &mut |_| true);
    assert!(matches!(r, Err(SolveError::Config(_))), "{r:?}");
}

#[test]
fn converging_problem_stops_early_with_the_same_answer() {
    let grid = Grid::new(vec![axis(-3.0, 1.0, 61), axis(-1.0, 2.0, 61)], 1 << 20).unwrap();
    let l = grid.sample(|s| -s[0]);
    let cfg = SolverConfig { stop_on_convergence: true, tolerance: 1e-3, ..config(Accuracy::High, 30.0) };
    let mut residuals = Vec::new();
    let (early, report) = solve(&grid, &DoubleIntegrator::new(1.0), &l, &l, &cfg, &mut |p| {
        residuals.extend(p.residual);
        true
    })
    .unwrap();
    println!("converged: {report:?}");
    assert_eq!(report.stop, StopReason::Converged);
    assert!(report.time_reached < 30.0 && report.time_reached >= 1.0);
    assert!(report.residual.unwrap() < 1e-3);
    assert_eq!(report.sign_changes_last_second, Some(0));
    assert!(!residuals.is_empty());
    // Running on to the horizon changes no sign.
    let full_cfg = SolverConfig { stop_on_convergence: false, ..cfg.clone() };
    let (full, full_report) = run(&grid, &DoubleIntegrator::new(1.0), &l, &l, &full_cfg);
    assert_eq!(full_report.stop, StopReason::HorizonReached);
    assert!((full_report.time_reached - 30.0).abs() < 1e-12);
    let flips = early.iter().zip(&full).filter(|(a, b)| (**a >= 0.0) != (**b >= 0.0)).count();
    assert_eq!(flips, 0);
}

// ---------------------------------------------------------------------------------------------
// 4. Dimensions 1 to 6.

#[test]
fn one_dimensional_drift_is_exact_on_a_linear_value() {
    // x' = 1 + u, |u| <= 1/2, l = 1 - x: B(x, -t) = 1 - x - t/2; at t = 2, B = -x.
    let grid = Grid::new(vec![axis(-2.0, 2.0, 41)], 1 << 20).unwrap();
    let l = grid.sample(|s| 1.0 - s[0]);
    let dynamics = Drift { c: vec![1.0], control: vec![Some(0)], lo: vec![-0.5], hi: vec![0.5] };
    for acc in LEVELS {
        let (b, report) = run(&grid, &dynamics, &l, &l, &config(acc, 2.0));
        let mut x = [0.0];
        for (p, &v) in b.iter().enumerate() {
            grid.point(p, &mut x);
            assert!((v as f64 + x[0]).abs() < 1e-4, "{acc:?}: B({}) = {v}", x[0]);
        }
        // dt = 0.75 / (1.5 / 0.1) = 0.05: 40 steps.
        assert_eq!(report.steps, 40, "{acc:?}");
        assert_eq!(report.rk_stages, acc.rk_stages());
    }
}

#[test]
fn five_and_six_dimensional_solves_respect_the_symmetry_of_the_problem() {
    for (n, points, acc) in [(5usize, 9usize, Accuracy::High), (6, 5, Accuracy::VeryHigh)] {
        let grid = Grid::new(vec![axis(-1.0, 1.0, points); n], 1 << 20).unwrap();
        let l = grid.sample(|s| 0.6 - s.iter().map(|x| x * x).sum::<f64>().sqrt());
        let dynamics = Contracting { n, lo: [-0.2], hi: [0.2] };
        let (b, report) = run(&grid, &dynamics, &l, &l, &config(acc, 0.5));
        assert!(b.iter().all(|v| v.is_finite()));
        assert!(b.iter().zip(&l).all(|(v, t)| v <= t), "{n}-D: B <= target after every step");
        assert!(b.iter().zip(&l).any(|(v, t)| v < &(t - 1e-3)), "{n}-D: nothing happened");
        // The dynamics and l are symmetric under swapping any two axes.
        let mut idx = vec![0usize; n];
        let mut worst = 0f32;
        for p in 0..grid.len() {
            grid.unravel(p, &mut idx);
            for k in 1..n {
                let mut swapped = idx.clone();
                swapped.swap(0, k);
                worst = worst.max((b[p] - b[grid.ravel(&swapped)]).abs());
            }
        }
        println!("{n}-D {acc:?}: {} steps, asymmetry {worst:.2e}", report.steps);
        assert!(worst < 1e-4, "{n}-D: asymmetry {worst}");
    }
}
