//! Tests of the filter QP (`hycbf::filter::qp`): a table of small problems with answers worked out
//! by hand, input validation, and property tests of the fast path against clarabel.

use hycbf::filter::qp::{solve, solve_clarabel, tolerance, violation, BoxQp, QpError, QpMethod, QpSolution, QpStatus};
use proptest::collection::vec;
use proptest::prelude::*;
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

/// The system allocator, counting the allocations each thread makes (so that tests running in
/// parallel do not see each other's).
struct CountingAllocator;

thread_local! {
    static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
}

unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.with(|n| n.set(n.get() + 1));
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

fn allocations() -> usize {
    ALLOCATIONS.with(|n| n.get())
}

/// A problem that owns its data.
#[derive(Debug, Clone)]
struct Problem {
    u_nom: Vec<f64>,
    lo: Vec<f64>,
    hi: Vec<f64>,
    a: Vec<f64>,
    b: Vec<f64>,
}

impl Problem {
    fn qp(&self) -> BoxQp<'_> {
        BoxQp { u_nom: &self.u_nom, lo: &self.lo, hi: &self.hi, a: &self.a, b: &self.b }
    }

    fn m(&self) -> usize {
        self.u_nom.len()
    }

    fn solve_with(&self, f: fn(&BoxQp, &mut [f64]) -> Result<QpSolution, QpError>) -> (Vec<f64>, QpSolution) {
        let mut u = vec![f64::NAN; self.m()];
        let solution = f(&self.qp(), &mut u).expect("a valid problem solves");
        (u, solution)
    }

    fn row(&self, k: usize) -> &[f64] {
        &self.a[k * self.m()..(k + 1) * self.m()]
    }

    fn objective(&self, u: &[f64]) -> f64 {
        u.iter().zip(&self.u_nom).map(|(x, y)| (x - y) * (x - y)).sum()
    }

    fn in_box(&self, u: &[f64]) -> bool {
        (0..self.m()).all(|j| self.lo[j] <= u[j] && u[j] <= self.hi[j])
    }

    /// Every constraint holds at u within `factor` times its tolerance.
    fn satisfied(&self, u: &[f64], factor: f64) -> bool {
        let p = self.qp();
        (0..self.b.len()).all(|k| {
            let a_u: f64 = self.row(k).iter().zip(u).map(|(a, x)| a * x).sum();
            self.b[k] - a_u <= factor * tolerance(&p, k)
        })
    }

    /// The signed largest violation `max_k (b_k - a_k u)`.
    fn largest_violation(&self, u: &[f64]) -> f64 {
        (0..self.b.len())
            .map(|k| self.b[k] - self.row(k).iter().zip(u).map(|(a, x)| a * x).sum::<f64>())
            .fold(f64::NEG_INFINITY, f64::max)
    }

    /// The scale of the rows' values over the box: what t* is measured against.
    fn row_scale(&self) -> f64 {
        (0..self.b.len())
            .map(|k| {
                let reach: f64 =
                    (0..self.m()).map(|j| self.row(k)[j].abs() * self.lo[j].abs().max(self.hi[j].abs())).sum();
                self.b[k].abs() + reach
            })
            .fold(0.0, f64::max)
    }

    /// The size of the box and of u_nom, what distances are measured against.
    fn control_scale(&self) -> f64 {
        self.lo.iter().chain(&self.hi).chain(&self.u_nom).fold(0.0, |acc: f64, v| acc.max(v.abs()))
    }
}

fn problem(u_nom: &[f64], lo: &[f64], hi: &[f64], a: &[f64], b: &[f64]) -> Problem {
    Problem { u_nom: u_nom.to_vec(), lo: lo.to_vec(), hi: hi.to_vec(), a: a.to_vec(), b: b.to_vec() }
}

/// One row of the table: a problem, the status it must get, the answer and (when infeasible) t*.
struct Case {
    name: &'static str,
    problem: Problem,
    status: QpStatus,
    u: Vec<f64>,
    t: f64,
}

fn case(name: &'static str, problem: Problem, status: QpStatus, u: &[f64], t: f64) -> Case {
    Case { name, problem, status, u: u.to_vec(), t }
}

fn table() -> Vec<Case> {
    use QpStatus::{Infeasible, Modified, Unchanged};
    let b2 = [-1.0, -1.0];
    let t2 = [1.0, 1.0];
    let b3 = [-2.0, -2.0, -2.0];
    let t3 = [2.0, 2.0, 2.0];
    let acc = 4856.0;
    vec![
        // One control.
        case("m1 unchanged", problem(&[1.0], &[-2.0], &[2.0], &[1.0], &[0.0]), Unchanged, &[1.0], 0.0),
        case("m1 lower bound from a row", problem(&[-1.0], &[-2.0], &[2.0], &[1.0], &[0.5]), Modified, &[0.5], 0.0),
        case(
            "m1 upper bound from a negative row",
            problem(&[1.5], &[-2.0], &[2.0], &[-2.0], &[-1.0]),
            Modified,
            &[0.5],
            0.0,
        ),
        case("m1 nominal outside the box", problem(&[7.0], &[-2.0], &[2.0], &[], &[]), Modified, &[2.0], 0.0),
        case(
            "m1 interval of two rows",
            problem(&[3.0], &[-5.0], &[5.0], &[1.0, -1.0], &[-1.0, -2.0]),
            Modified,
            &[2.0],
            0.0,
        ),
        case("m1 row beyond the box", problem(&[0.0], &[-2.0], &[2.0], &[1.0], &[3.0]), Infeasible, &[2.0], 1.0),
        case(
            "m1 infeasible pair",
            problem(&[-1.0], &[-2.0], &[2.0], &[1.0, -1.0], &[1.0, 0.0]),
            Infeasible,
            &[0.5],
            0.5,
        ),
        case("m1 degenerate row satisfied", problem(&[1.0], &[-2.0], &[2.0], &[0.0], &[-0.5]), Unchanged, &[1.0], 0.0),
        case(
            "m1 degenerate row violated",
            problem(&[1.0], &[-2.0], &[2.0], &[0.0, 1.0], &[0.25, 0.0]),
            Infeasible,
            &[1.0],
            0.25,
        ),
        case("m1 fixed control", problem(&[0.0], &[1.0], &[1.0], &[1.0], &[0.5]), Modified, &[1.0], 0.0),
        // Two controls.
        case("m2 unchanged", problem(&[0.5, 0.5], &b2, &t2, &[1.0, 1.0], &[0.5]), Unchanged, &[0.5, 0.5], 0.0),
        case(
            "m2 projection onto a half-plane",
            problem(&[0.0, 0.0], &b2, &t2, &[1.0, 1.0], &[1.0]),
            Modified,
            &[0.5, 0.5],
            0.0,
        ),
        // Active: u1 <= 1 and u1 + u2 >= 1, multipliers 2 and 3.
        case(
            "m2 row and bound active",
            problem(&[0.0, -3.0], &b2, &t2, &[1.0, 1.0], &[1.0]),
            Modified,
            &[1.0, 0.0],
            0.0,
        ),
        case(
            "m2 vertex of two rows",
            problem(&[0.0, 0.0], &[-3.0, -3.0], &[3.0, 3.0], &[1.0, 0.0, 0.0, 1.0], &[1.0, 2.0]),
            Modified,
            &[1.0, 2.0],
            0.0,
        ),
        case(
            "m2 parallel rows, the second binds",
            problem(&[0.0, 0.0], &[-3.0, -3.0], &[3.0, 3.0], &[1.0, 1.0, 2.0, 2.0], &[1.0, 3.0]),
            Modified,
            &[0.75, 0.75],
            0.0,
        ),
        case(
            "m2 opposite rows make a line",
            problem(&[2.0, -2.0], &[-3.0, -3.0], &[3.0, 3.0], &[1.0, 1.0, -1.0, -1.0], &[1.0, -1.0]),
            Modified,
            &[2.5, -1.5],
            0.0,
        ),
        case(
            "m2 degenerate row satisfied",
            problem(&[0.0, 0.0], &b2, &t2, &[0.0, 0.0, 1.0, 0.0], &[0.0, 0.5]),
            Modified,
            &[0.5, 0.0],
            0.0,
        ),
        case(
            "m2 degenerate row violated",
            problem(&[0.3, 5.0], &b2, &t2, &[0.0, 0.0], &[2.0]),
            Infeasible,
            &[0.3, 1.0],
            2.0,
        ),
        case(
            "m2 row beyond the box",
            problem(&[0.0, 0.0], &b2, &t2, &[1.0, 1.0], &[3.0]),
            Infeasible,
            &[1.0, 1.0],
            1.0,
        ),
        // t* = 0.5 on the line u1 = 0; the second stage keeps u2 of u_nom.
        case(
            "m2 infeasible pair",
            problem(&[0.7, 0.3], &b2, &t2, &[1.0, 0.0, -1.0, 0.0], &[0.5, 0.5]),
            Infeasible,
            &[0.0, 0.3],
            0.5,
        ),
        // Three rows that cannot hold together: t* = 1/3 where all three are equally violated.
        case(
            "m2 infeasible triangle",
            problem(&[0.0, 0.0], &[-5.0, -5.0], &[5.0, 5.0], &[1.0, 0.0, 0.0, 1.0, -1.0, -1.0], &[1.0, 1.0, -1.0]),
            Infeasible,
            &[2.0 / 3.0, 2.0 / 3.0],
            1.0 / 3.0,
        ),
        // Three controls.
        case(
            "m3 unchanged",
            problem(&[1.0, 1.0, 1.0], &b3, &t3, &[1.0, 1.0, 1.0], &[2.0]),
            Unchanged,
            &[1.0, 1.0, 1.0],
            0.0,
        ),
        case(
            "m3 projection onto a plane",
            problem(&[0.0, 0.0, 0.0], &b3, &t3, &[1.0, 1.0, 1.0], &[3.0]),
            Modified,
            &[1.0, 1.0, 1.0],
            0.0,
        ),
        case(
            "m3 plane and a bound",
            problem(&[0.0, 0.0, 3.0], &b3, &t3, &[1.0, 1.0, 1.0], &[6.0]),
            Modified,
            &[2.0, 2.0, 2.0],
            0.0,
        ),
        case(
            "m3 two rows",
            problem(&[0.0, 0.0, 0.0], &b3, &t3, &[1.0, 1.0, 0.0, 0.0, 1.0, 1.0], &[1.0, 1.0]),
            Modified,
            &[1.0 / 3.0, 2.0 / 3.0, 1.0 / 3.0],
            0.0,
        ),
        case(
            "m3 row beyond the box",
            problem(&[0.0, 0.0, 0.0], &[-1.0; 3], &[1.0; 3], &[1.0, 1.0, 1.0], &[4.0]),
            Infeasible,
            &[1.0, 1.0, 1.0],
            1.0,
        ),
        case(
            "m3 degenerate row violated",
            problem(&[0.1, 0.2, 9.0], &b3, &t3, &[0.0, 0.0, 0.0], &[1.0]),
            Infeasible,
            &[0.1, 0.2, 2.0],
            1.0,
        ),
        // ACC-scaled numbers: a ~ 6e-4, b ~ 1..10, |u| <= 4856.
        case("acc m1 brake", problem(&[0.0], &[-acc], &[acc], &[6.1e-4], &[1.2]), Modified, &[1.2 / 6.1e-4], 0.0),
        case(
            "acc m1 beyond the brake",
            problem(&[0.0], &[-acc], &[acc], &[6.1e-4], &[10.0]),
            Infeasible,
            &[acc],
            10.0 - 6.1e-4 * acc,
        ),
        case(
            "acc m2 rows of different scales",
            problem(&[0.0, 0.0], &[-acc, -1.0], &[acc, 1.0], &[6e-4, 0.0, 0.0, 50.0], &[1.0, 20.0]),
            Modified,
            &[1.0 / 6e-4, 0.4],
            0.0,
        ),
        case(
            "acc m2 unchanged near the boundary",
            problem(&[1.0 / 6e-4, 0.0], &[-acc, -1.0], &[acc, 1.0], &[6e-4, 0.0], &[1.0]),
            Unchanged,
            &[1.0 / 6e-4, 0.0],
            0.0,
        ),
        // Four controls go through clarabel.
        case(
            "m4 projection onto a hyperplane",
            problem(&[0.0; 4], &[-2.0; 4], &[2.0; 4], &[1.0; 4], &[2.0]),
            Modified,
            &[0.5; 4],
            0.0,
        ),
        case(
            "m4 row beyond the box",
            problem(&[0.0; 4], &[-1.0; 4], &[1.0; 4], &[1.0; 4], &[5.0]),
            Infeasible,
            &[1.0; 4],
            1.0,
        ),
        case(
            "m4 degenerate row violated",
            problem(&[0.5, 3.0, 0.0, 0.0], &[-1.0; 4], &[1.0; 4], &[0.0; 4], &[0.5]),
            Infeasible,
            &[0.5, 1.0, 0.0, 0.0],
            0.5,
        ),
    ]
}

fn check_case(c: &Case, which: &str, u: &[f64], s: &QpSolution) {
    let p = &c.problem;
    assert_eq!(s.status, c.status, "{} ({which}): status", c.name);
    assert!(p.in_box(u), "{} ({which}): {u:?} leaves the box", c.name);
    for j in 0..p.m() {
        let width = (p.hi[j] - p.lo[j]).max(1.0);
        assert!((u[j] - c.u[j]).abs() <= 1e-7 * width, "{} ({which}): u = {u:?}, expected {:?}", c.name, c.u);
    }
    match c.status {
        QpStatus::Unchanged => {
            let same_bits = u.iter().zip(&p.u_nom).all(|(x, y)| x.to_bits() == y.to_bits());
            assert!(same_bits, "{} ({which}): Unchanged must return u_nom bit for bit", c.name);
        }
        QpStatus::Modified => {
            assert!(p.satisfied(u, 1.0), "{} ({which}): a constraint is violated", c.name);
        }
        QpStatus::Infeasible => {
            let scale = p.row_scale().max(1.0);
            assert!(s.max_violation > 0.0, "{} ({which}): t* must be positive", c.name);
            assert!(
                (s.max_violation - c.t).abs() <= 1e-7 * scale,
                "{} ({which}): t* = {}, expected {}",
                c.name,
                s.max_violation,
                c.t
            );
        }
    }
    assert_eq!(s.max_violation, violation(&p.qp(), u), "{} ({which}): max_violation", c.name);
}

#[test]
fn table_of_small_problems_has_the_worked_out_answers() {
    for c in table() {
        let (u, s) = c.problem.solve_with(solve);
        check_case(&c, "solve", &u, &s);
        let expected_method = match c.problem.m() {
            1 => QpMethod::ClosedForm,
            2 | 3 => QpMethod::ActiveSet,
            _ => QpMethod::Clarabel,
        };
        assert_eq!(s.method, expected_method, "{}: method", c.name);
        let (u, s) = c.problem.solve_with(solve_clarabel);
        check_case(&c, "solve_clarabel", &u, &s);
        assert_eq!(s.method, QpMethod::Clarabel, "{}: clarabel method", c.name);
    }
}

#[test]
fn violation_within_tolerance_leaves_u_nom_unchanged_bit_for_bit() {
    // u_nom = 1/6e-4 rounded, then nudged a few ulps below the boundary of the ACC-scaled row.
    let boundary = 1.0 / 6e-4;
    let u_nom = boundary - 4.0 * f64::EPSILON * boundary;
    let p = problem(&[u_nom], &[-4856.0], &[4856.0], &[6e-4], &[1.0]);
    assert!(violation(&p.qp(), &p.u_nom) > 0.0, "the nudge must produce a violation");
    let (u, s) = p.solve_with(solve);
    assert_eq!(s.status, QpStatus::Unchanged);
    assert_eq!(u[0].to_bits(), u_nom.to_bits());
    // Well beyond the tolerance the same row modifies u.
    let p = problem(&[boundary - 1e-3], &[-4856.0], &[4856.0], &[6e-4], &[1.0]);
    let (u, s) = p.solve_with(solve);
    assert_eq!(s.status, QpStatus::Modified);
    assert!(p.satisfied(&u, 1.0));
}

#[test]
fn nominal_outside_the_box_is_never_unchanged() {
    let p = problem(&[2.5, 0.0], &[-1.0, -1.0], &[1.0, 1.0], &[], &[]);
    let (u, s) = p.solve_with(solve);
    assert_eq!(s.status, QpStatus::Modified);
    assert_eq!(u, vec![1.0, 0.0]);
}

#[test]
fn infeasible_answer_is_not_u_nom_and_minimises_the_largest_violation() {
    // u_nom sits in the box but violates both rows; the answer balances them.
    let p = problem(&[0.0, 0.0], &[-1.0, -1.0], &[1.0, 1.0], &[1.0, 0.0, 0.0, 1.0], &[2.0, 3.0]);
    let (u, s) = p.solve_with(solve);
    assert_eq!(s.status, QpStatus::Infeasible);
    // Both at the upper bounds: violations 1 and 2, t* = 2; u1 = 1 is not forced, the second
    // stage keeps u1 as close to 0 as row 0's violation <= 2 allows, i.e. u1 = 0.
    assert!((s.max_violation - 2.0).abs() < 1e-12, "{s:?}");
    assert!((u[1] - 1.0).abs() < 1e-12 && u[0].abs() < 1e-12, "{u:?}");
}

#[test]
fn invalid_input_is_an_error_that_names_the_culprit() {
    let ok = problem(&[0.0, 0.0], &[-1.0, -1.0], &[1.0, 1.0], &[1.0, 1.0], &[0.0]);
    let cases: Vec<(Problem, usize, QpError)> = vec![
        (problem(&[], &[], &[], &[], &[]), 0, QpError::NoControls),
        (Problem { lo: vec![-1.0], ..ok.clone() }, 2, QpError::Dimension { what: "lo", expected: 2, found: 1 }),
        (Problem { hi: vec![1.0; 3], ..ok.clone() }, 2, QpError::Dimension { what: "hi", expected: 2, found: 3 }),
        (ok.clone(), 3, QpError::Dimension { what: "u", expected: 2, found: 3 }),
        (Problem { a: vec![1.0, 1.0, 1.0], ..ok.clone() }, 2, QpError::Dimension { what: "a", expected: 2, found: 3 }),
        (Problem { b: vec![0.0, 1.0], ..ok.clone() }, 2, QpError::Dimension { what: "a", expected: 4, found: 2 }),
        (Problem { u_nom: vec![0.0, f64::NAN], ..ok.clone() }, 2, QpError::NonFinite { what: "u_nom", index: 1 }),
        (Problem { a: vec![1.0, f64::INFINITY], ..ok.clone() }, 2, QpError::NonFinite { what: "a", index: 1 }),
        (Problem { b: vec![f64::NEG_INFINITY], ..ok.clone() }, 2, QpError::NonFinite { what: "b", index: 0 }),
        (Problem { hi: vec![1.0, 1e200], ..ok.clone() }, 2, QpError::TooLarge { what: "hi", index: 1 }),
        (Problem { lo: vec![-1.0, 2.0], ..ok.clone() }, 2, QpError::InvertedBox { index: 1 }),
    ];
    for (p, u_len, expected) in cases {
        for f in [solve, solve_clarabel] {
            let mut u = vec![7.0; u_len];
            let got = f(&p.qp(), &mut u);
            assert_eq!(got, Err(expected.clone()), "{p:?}");
            assert!(u.iter().all(|&x| x == 7.0), "u must be untouched on error");
        }
    }
    let message = QpError::InvertedBox { index: 1 }.to_string();
    assert!(message.contains("lo[1] > hi[1]"), "{message}");
}

#[test]
fn violation_and_tolerance_follow_their_formulas() {
    let p = problem(&[0.0, 0.0], &[-4.0, -1.0], &[2.0, 3.0], &[1.0, -2.0, 0.5, 0.5], &[1.0, -10.0]);
    let q = p.qp();
    assert_eq!(violation(&q, &[0.0, 0.0]), 1.0);
    assert_eq!(violation(&q, &[0.0, -1.0]), 0.0);
    assert_eq!(violation(&q, &[-4.0, 3.0]), 11.0);
    // |b| + |1| * 4 + |-2| * 3 = 11.
    assert!((tolerance(&q, 0) - 1e-9 * 11.0).abs() < 1e-24);
    assert!((tolerance(&q, 1) - 1e-9 * (10.0 + 2.0 + 1.5)).abs() < 1e-24);
    assert_eq!(tolerance(&q, 2), 0.0);
}

#[test]
fn fast_path_does_not_allocate() {
    // Every status for m = 1, 2, 3, and the largest fast problem (eight rows, infeasible).
    let mut problems: Vec<Problem> = table().into_iter().map(|c| c.problem).filter(|p| p.m() <= 3).collect();
    problems.push(problem(
        &[0.3, -0.2, 0.1],
        &[-1.0; 3],
        &[1.0; 3],
        &[
            1.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, -1.0, 1.0, 1.0, 1.0,
            -1.0, -1.0, -1.0,
        ],
        &[0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 2.0, 2.0],
    ));
    let mut statuses = Vec::with_capacity(problems.len());
    for p in &problems {
        let mut u = vec![0.0; p.m()];
        let qp = p.qp();
        let before = allocations();
        let solution = solve(&qp, &mut u).expect("a valid problem solves");
        let made = allocations() - before;
        assert_ne!(solution.method, QpMethod::Clarabel, "{p:?} left the fast path");
        assert_eq!(made, 0, "{p:?}: {made} heap allocations on the fast path");
        statuses.push(solution.status);
    }
    assert!(statuses.contains(&QpStatus::Infeasible) && statuses.contains(&QpStatus::Modified));
    // The counter does count: the clarabel path allocates.
    let p = &problems[1];
    let mut u = vec![0.0; p.m()];
    let before = allocations();
    solve_clarabel(&p.qp(), &mut u).expect("a valid problem solves");
    assert!(allocations() > before, "the allocation counter counts nothing");
}

#[test]
fn more_than_eight_constraints_go_through_clarabel() {
    // Nine copies of u1 + u2 >= 1 with growing right-hand sides: the last one binds.
    let a: Vec<f64> = [1.0, 1.0].repeat(9);
    let b: Vec<f64> = (0..9).map(|i| 0.5 + 0.1 * i as f64).collect();
    let p = problem(&[0.0, 0.0], &[-2.0, -2.0], &[2.0, 2.0], &a, &b);
    let (u, s) = p.solve_with(solve);
    assert_eq!(s.method, QpMethod::Clarabel);
    assert_eq!(s.status, QpStatus::Modified);
    assert!((u[0] - 0.65).abs() < 1e-9 && (u[1] - 0.65).abs() < 1e-9, "{u:?}");
}

// ---------------------------------------------------------------------------------------------
// Random problems.

/// A random problem: box half-widths across six decades, rows with magnitudes across six decades
/// (some exactly zero), right-hand sides anchored at random points so that feasible, tight and
/// infeasible problems all occur.
fn random_problem(max_m: usize) -> impl Strategy<Value = Problem> {
    (1..=max_m, 0usize..=5)
        .prop_flat_map(|(m, k)| {
            (
                vec((-2.0f64..4.0, -1.0f64..1.0, -3.0f64..3.0), m),
                vec((-4.0f64..2.0, any::<bool>(), 0u8..8, -1.2f64..1.2), k * m),
                vec(-0.6f64..0.6, k),
            )
        })
        .prop_map(|(controls, coefficients, offsets)| {
            let m = controls.len();
            let k = offsets.len();
            let width: Vec<f64> = controls.iter().map(|c| 10f64.powf(c.0)).collect();
            let centre: Vec<f64> = controls.iter().zip(&width).map(|(c, w)| c.1 * w).collect();
            let lo: Vec<f64> = centre.iter().zip(&width).map(|(c, w)| c - w).collect();
            let hi: Vec<f64> = centre.iter().zip(&width).map(|(c, w)| c + w).collect();
            let u_nom: Vec<f64> = controls.iter().zip(&centre).zip(&width).map(|((c, x), w)| x + c.2 * w).collect();
            let mut a = vec![0.0; k * m];
            let mut b = vec![0.0; k];
            for i in 0..k {
                let mut anchor_value = 0.0;
                let mut reach = 0.0;
                for j in 0..m {
                    let (log_mag, negative, zero, anchor) = coefficients[i * m + j];
                    // One coefficient in eight is exactly zero (a whole row now and then).
                    let v = if zero == 0 { 0.0 } else { 10f64.powf(log_mag) * if negative { -1.0 } else { 1.0 } };
                    a[i * m + j] = v;
                    anchor_value += v * (centre[j] + anchor * width[j]);
                    reach += v.abs() * width[j];
                }
                b[i] = anchor_value + offsets[i] * reach.max(1e-3);
            }
            Problem { u_nom, lo, hi, a, b }
        })
}

fn config() -> ProptestConfig {
    ProptestConfig { cases: 2000, ..ProptestConfig::default() }
}

proptest! {
    #![proptest_config(config())]

    /// Distances are measured against the box size (its largest width): clarabel is an
    /// interior-point solver whose accuracy is relative to the whole problem, and a control whose
    /// box is 1e-6 of another's is resolved no better than that.
    #[test]
    fn fast_path_agrees_with_clarabel(p in random_problem(5)) {
        let (u, s) = p.solve_with(solve);
        let (uc, sc) = p.solve_with(solve_clarabel);
        let m = p.m();
        let fast = m <= 3;
        prop_assert!(p.in_box(&u), "solve leaves the box: {:?}", u);
        prop_assert!(p.in_box(&uc), "solve_clarabel leaves the box: {:?}", uc);
        prop_assert_eq!(
            s.status == QpStatus::Infeasible,
            sc.status == QpStatus::Infeasible,
            "feasibility: {:?} vs {:?}", s, sc
        );
        prop_assert_eq!(s.status == QpStatus::Unchanged, sc.status == QpStatus::Unchanged);
        prop_assert_eq!(s.max_violation, violation(&p.qp(), &u));
        let box_size = (0..m).map(|j| p.hi[j] - p.lo[j]).fold(0.0, f64::max);
        let distance_scale = p.control_scale();
        let objective_tol = 1e-6 * distance_scale * distance_scale;
        let t_scale = p.row_scale();
        match s.status {
            QpStatus::Unchanged => {
                prop_assert_eq!(&u, &p.u_nom);
            }
            QpStatus::Modified => {
                // The fast path meets the tolerance itself; clarabel within its own accuracy.
                prop_assert!(p.satisfied(&u, if fast { 1.0 } else { 100.0 }), "{:?}", u);
                prop_assert!(
                    p.objective(&u) <= p.objective(&uc) + objective_tol,
                    "objective {} worse than clarabel's {}", p.objective(&u), p.objective(&uc)
                );
                // The minimiser is unique: the answers agree, unless the fast one is measurably
                // better (then clarabel's answer is the inaccurate one).
                let better = p.objective(&u) < p.objective(&uc) - objective_tol;
                for j in 0..m {
                    prop_assert!(
                        better || (u[j] - uc[j]).abs() <= 1e-5 * box_size,
                        "u = {:?} ({:?}), clarabel {:?} ({:?})", u, s, uc, sc
                    );
                }
            }
            QpStatus::Infeasible => {
                prop_assert!(s.max_violation > 0.0);
                prop_assert!(
                    (s.max_violation - sc.max_violation).abs() <= 1e-6 * t_scale,
                    "t* = {} vs clarabel {}", s.max_violation, sc.max_violation
                );
                // t* of the fast path is exact: never worse than clarabel's beyond round-off.
                prop_assert!(
                    !fast || s.max_violation <= sc.max_violation + 1e-12 * t_scale,
                    "t* = {} worse than clarabel's {}", s.max_violation, sc.max_violation
                );
                // Closeness to u_nom compares among points of equal largest violation; where
                // clarabel's t* is no larger the fast answer must be at least as close. (u itself is
                // not compared: where a control's effect on t is below t*'s round-off, tiny
                // differences in t* move it a long way, both answers being right.)
                if sc.max_violation <= s.max_violation {
                    prop_assert!(
                        p.objective(&u) <= p.objective(&uc) + objective_tol,
                        "objective {} worse than clarabel's {}", p.objective(&u), p.objective(&uc)
                    );
                }
            }
        }
    }

    /// Independent of clarabel: a Modified answer satisfies the variational inequality of a
    /// projection, `(u_nom - u) · (w - u) <= 0`, at every feasible box point w; an Infeasible one
    /// has no box point with a smaller largest violation.
    #[test]
    fn answers_are_optimal_against_sampled_points(
        p in random_problem(3),
        samples in vec(vec(0.0f64..=1.0, 3), 64),
    ) {
        let (u, s) = p.solve_with(solve);
        let m = p.m();
        let scale = p.control_scale();
        for z in &samples {
            let w: Vec<f64> = (0..m).map(|j| p.lo[j] + z[j] * (p.hi[j] - p.lo[j])).collect();
            match s.status {
                QpStatus::Unchanged => {}
                QpStatus::Modified => {
                    if p.satisfied(&w, 0.0) {
                        let inner: f64 = (0..m).map(|j| (p.u_nom[j] - u[j]) * (w[j] - u[j])).sum();
                        prop_assert!(inner <= 1e-7 * scale * scale, "w = {:?} beats u = {:?}", w, u);
                    }
                }
                QpStatus::Infeasible => {
                    prop_assert!(
                        p.largest_violation(&w) >= s.max_violation - 1e-7 * p.row_scale(),
                        "w = {:?} has a smaller largest violation than {}", w, s.max_violation
                    );
                }
            }
        }
    }
}
