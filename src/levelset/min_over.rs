//! The solve over several dynamics at once: the Hamiltonian minimised over the modes.
//!
//! Owns: `solve_min_over`, the CBVF of docs/method.md ("The global CBF, computed") with
//! `H(x, p) = min_q max_{u in U_q} p·(f_q(x) + g_q(x) u)`: the mode may change at any instant and
//! the controller knows it, so the value must hold under the worst mode. Its Lax-Friedrichs form
//! takes the dissipation that dominates every mode's, `a_i(x) = max_q a_i^q(x)`:
//!
//! ```text
//! rate(x) = sum_i a_i (p+_i - p-_i) / (2 dx_i) + min_q H_q(x)
//! H_q(x)  = sum_i s_i f^q_i / (2 dx_i) + sum_j max(sigma_j u_min^q_j, sigma_j u_max^q_j)
//!           with s_i = p-_i + p+_i and sigma_j = sum_i s_i g^q_ij / (2 dx_i)
//! ```
//!
//! (`p-`, `p+` undivided one-sided differences, as in `hamiltonian`). `MinOverModes` holds those
//! coefficients as compact `f32` arrays, built once per solve, and evaluates them on one line of
//! the grid for the stepper (`axis_pass` per axis, then `combine`). One dynamics is `solve`
//! itself, bit for bit. It must not know about specs, mode names, time stepping or convergence.

// Loops index several arrays at the same position on purpose.
#![allow(clippy::needless_range_loop)]

use std::time::Instant;

use rayon::prelude::*;

use super::derivatives::Scheme;
use super::hamiltonian::{finite_f32, Coef, SETUP_CHUNK};
use super::lanes::Real;
use super::lines::Lines;
use super::time::Stepper;
use super::{ControlAffine, Hooks, NoCheckpoints, Progress, Run, SolveError, SolveReport, SolverConfig};
use crate::grid::{Grid, MAX_AXES};

/// The backward CBVF of `solve` under every dynamics of `dynamics` at once: dB/dt = -H(x, grad B)
/// with `H = min_q max_{u in U_q} p·(f_q + g_q u)`, after every full RK step B <- min(B, target),
/// with the schemes, time step rule, convergence rule and progress of `solve`. With one dynamics
/// it is `solve`.
pub fn solve_min_over(
    grid: &Grid,
    dynamics: &[&dyn ControlAffine],
    initial: &[f32],
    target: &[f32],
    cfg: &SolverConfig,
    on_progress: &mut dyn FnMut(&Progress) -> bool,
) -> Result<(Vec<f32>, SolveReport), SolveError> {
    let started = Instant::now();
    match dynamics {
        [] => Err(SolveError::Config("a solve over modes needs at least one mode's dynamics".into())),
        [one] => super::solve(grid, *one, initial, target, cfg, on_progress),
        _ => {
            for d in dynamics {
                super::check_inputs(grid, *d, initial, target, cfg)?;
            }
            let modes = MinOverModes::build(grid, dynamics)?;
            let dt = super::time_step(modes.max_speed, cfg)?;
            let stepper = Stepper::min_over(Lines::new(grid), modes, &grid.spacings(), cfg.accuracy.rk_stages());
            let hooks = Hooks { resume: None, checkpoints: &mut NoCheckpoints, on_progress };
            Run { lines: Lines::new(grid), dt, cfg, started }.run(stepper, initial, target, hooks)
        }
    }
}

/// A linear form `sum_i s_i c_i(x)` of the lines `s_i`, as `(slot, c_i)` (the slot of an axis in
/// `MinOverModes::axes`): one mode's drift, `c_i = f^q_i / (2 dx_i)`, or one control's column,
/// `c_i = g^q_ij / (2 dx_i)`. Modes that share one (the same column under other bounds, as the
/// modes of both examples do, or the same drift, as Dubins' do) share its evaluation.
type LinearForm = Vec<(usize, Coef)>;

/// One mode's `H_q`, by the indices of its linear forms in `MinOverModes::forms`.
#[derive(Debug)]
struct ModeTerms {
    /// Its drift's form (none when the mode has no drift).
    drift: Option<usize>,
    /// Per control acting on some axis: its column's form and its bounds.
    controls: Vec<(usize, f32, f32)>,
}

/// Everything the stepper needs to evaluate the Hamiltonian minimised over the modes.
#[derive(Debug)]
pub(crate) struct MinOverModes {
    /// The grid axes some mode moves along, in order; their position here is their slot.
    pub axes: Vec<usize>,
    /// `a_i / (2 dx_i)` per slot, `a_i = max_q a_i^q`.
    dissipation: Vec<Coef>,
    /// The distinct linear forms of every mode.
    forms: Vec<LinearForm>,
    modes: Vec<ModeTerms>,
    /// `max_x sum_i a_i(x) / dx_i`, the CFL bound's denominator.
    pub max_speed: f64,
}

/// What the first pass over every mode's dynamics learns.
struct Survey {
    first_bad: Option<(usize, &'static str)>,
    max_speed: f64,
    /// `moves[i]`: some mode's `f_i` or `g_ij` is non-zero somewhere.
    moves: [bool; MAX_AXES],
    /// `drifts[q][i]`: mode q's `f_i` is non-zero somewhere.
    drifts: Vec<[bool; MAX_AXES]>,
    /// `acts[q][i * m_q + j]`: mode q's `g_ij` is non-zero somewhere (and its box is not a point).
    acts: Vec<Vec<bool>>,
}

impl Survey {
    fn merge(mut self, other: Survey) -> Survey {
        self.first_bad = match (self.first_bad, other.first_bad) {
            (Some(a), Some(b)) => Some(if a.0 <= b.0 { a } else { b }),
            (a, b) => a.or(b),
        };
        self.max_speed = self.max_speed.max(other.max_speed);
        for (a, b) in self.moves.iter_mut().zip(other.moves) {
            *a |= b;
        }
        for (a, b) in self.drifts.iter_mut().zip(&other.drifts) {
            for (x, y) in a.iter_mut().zip(b) {
                *x |= y;
            }
        }
        for (a, b) in self.acts.iter_mut().zip(&other.acts) {
            for (x, y) in a.iter_mut().zip(b) {
                *x |= y;
            }
        }
        self
    }
}

/// Where one mode's arrays sit among the full arrays of the fill pass.
struct ModeLayout {
    /// Slots whose drift array this mode has.
    drift: Vec<usize>,
    /// Per acting control: `(j, slots of its columns)`.
    controls: Vec<(usize, Vec<usize>)>,
}

impl MinOverModes {
    /// Evaluates every mode's dynamics on the grid and prepares the coefficients. The caller has
    /// checked the dimensions and the control bounds of each.
    pub fn build(grid: &Grid, dynamics: &[&dyn ControlAffine]) -> Result<MinOverModes, SolveError> {
        let n = grid.ndim();
        let len = grid.len();
        let spacing = grid.spacings();
        let ms: Vec<usize> = dynamics.iter().map(|d| d.n_controls()).collect();
        let m_max = ms.iter().copied().max().unwrap_or(0);
        let reach: Vec<Vec<f64>> = dynamics
            .iter()
            .map(|d| d.u_min().iter().zip(d.u_max()).map(|(lo, hi)| lo.abs().max(hi.abs())).collect())
            .collect();
        let n_chunks = len.div_ceil(SETUP_CHUNK);

        // Pass 1: check every value, find the structure and the largest speed.
        let empty = || Survey {
            first_bad: None,
            max_speed: 0.0,
            moves: [false; MAX_AXES],
            drifts: vec![[false; MAX_AXES]; dynamics.len()],
            acts: ms.iter().map(|&m| vec![false; n * m]).collect(),
        };
        let survey = (0..n_chunks)
            .into_par_iter()
            .map(|c| {
                let mut s = empty();
                let mut x = [0f64; MAX_AXES];
                let mut f = [0f64; MAX_AXES];
                let mut g = vec![0f64; n * m_max];
                'points: for p in c * SETUP_CHUNK..((c + 1) * SETUP_CHUNK).min(len) {
                    grid.point(p, &mut x[..n]);
                    let mut a_max = [0f64; MAX_AXES];
                    for (q, d) in dynamics.iter().enumerate() {
                        let m = ms[q];
                        f[..n].fill(0.0);
                        g[..n * m].fill(0.0);
                        d.eval(&x[..n], &mut f[..n], &mut g[..n * m]);
                        let bad = if !f[..n].iter().all(|&v| finite_f32(v)) {
                            Some("f")
                        } else if !g[..n * m].iter().all(|&v| finite_f32(v)) {
                            Some("g")
                        } else {
                            None
                        };
                        if let Some(what) = bad {
                            s.first_bad = Some((p, what));
                            break 'points;
                        }
                        for i in 0..n {
                            let mut a = f[i].abs();
                            for j in 0..m {
                                a += g[i * m + j].abs() * reach[q][j];
                                s.acts[q][i * m + j] |= g[i * m + j] != 0.0 && reach[q][j] != 0.0;
                            }
                            s.drifts[q][i] |= f[i] != 0.0;
                            a_max[i] = a_max[i].max(a);
                        }
                    }
                    let mut speed = 0.0;
                    for i in 0..n {
                        s.moves[i] |= a_max[i] != 0.0;
                        speed += a_max[i] / spacing[i];
                    }
                    s.max_speed = s.max_speed.max(speed);
                }
                s
            })
            .reduce(empty, Survey::merge);
        if let Some((point, what)) = survey.first_bad {
            return Err(SolveError::NonFiniteDynamics { point, what });
        }
        if !survey.max_speed.is_finite() {
            return Err(SolveError::Config(
                "the dynamics are so fast that the time step underflows; rescale the states".into(),
            ));
        }

        // The slots (moving axes) and, per mode, which arrays it needs.
        let axes: Vec<usize> = (0..n).filter(|&i| survey.moves[i]).collect();
        let layouts: Vec<ModeLayout> = (0..dynamics.len())
            .map(|q| {
                let m = ms[q];
                let drift = (0..axes.len()).filter(|&s| survey.drifts[q][axes[s]]).collect();
                let controls = (0..m)
                    .map(|j| (j, (0..axes.len()).filter(|&s| survey.acts[q][axes[s] * m + j]).collect::<Vec<_>>()))
                    .filter(|(_, cols)| !cols.is_empty())
                    .collect();
                ModeLayout { drift, controls }
            })
            .collect();
        // Full arrays: the dissipation per slot, then per mode its drifts and its columns.
        let count = axes.len()
            + layouts
                .iter()
                .map(|l| l.drift.len() + l.controls.iter().map(|c| c.1.len()).sum::<usize>())
                .sum::<usize>();
        let mut full: Vec<Vec<f32>> = (0..count).map(|_| vec![0f32; len]).collect();

        // Pass 2: fill the arrays, chunk by chunk; each task receives its chunk of every array,
        // in the order above.
        let mut tasks: Vec<Vec<&mut [f32]>> = (0..n_chunks).map(|_| Vec::new()).collect();
        for array in full.iter_mut() {
            for (t, c) in tasks.iter_mut().zip(array.chunks_mut(SETUP_CHUNK)) {
                t.push(c);
            }
        }
        tasks.into_par_iter().enumerate().for_each(|(c, mut slices)| {
            let mut x = [0f64; MAX_AXES];
            let mut f = [0f64; MAX_AXES];
            let mut g = vec![0f64; n * m_max];
            let start = c * SETUP_CHUNK;
            let points = slices.first().map_or(0, |s| s.len());
            for k in 0..points {
                grid.point(start + k, &mut x[..n]);
                let mut a_max = [0f64; MAX_AXES];
                let mut s = axes.len();
                for (q, d) in dynamics.iter().enumerate() {
                    let m = ms[q];
                    f[..n].fill(0.0);
                    g[..n * m].fill(0.0);
                    d.eval(&x[..n], &mut f[..n], &mut g[..n * m]);
                    for (slot, &i) in axes.iter().enumerate() {
                        let mut a = f[i].abs();
                        for j in 0..m {
                            a += g[i * m + j].abs() * reach[q][j];
                        }
                        a_max[slot] = a_max[slot].max(a);
                    }
                    let layout = &layouts[q];
                    for &slot in &layout.drift {
                        let i = axes[slot];
                        slices[s][k] = (f[i] * 0.5 / spacing[i]) as f32;
                        s += 1;
                    }
                    for (j, cols) in &layout.controls {
                        for &slot in cols {
                            let i = axes[slot];
                            slices[s][k] = (g[i * m + j] * 0.5 / spacing[i]) as f32;
                            s += 1;
                        }
                    }
                }
                for (slot, &i) in axes.iter().enumerate() {
                    slices[slot][k] = (a_max[slot] * 0.5 / spacing[i]) as f32;
                }
            }
        });

        let shape = grid.shape();
        let mut coefs = full.iter().map(|a| Coef::compress(shape, a, false));
        let dissipation: Vec<Coef> = (0..axes.len()).map(|_| coefs.next().expect("dissipation")).collect();
        let mut forms: Vec<LinearForm> = Vec::new();
        let mut form_of = |form: LinearForm| match forms.iter().position(|f| *f == form) {
            Some(k) => k,
            None => {
                forms.push(form);
                forms.len() - 1
            }
        };
        let modes = layouts
            .iter()
            .enumerate()
            .map(|(q, layout)| {
                let drift: LinearForm = layout.drift.iter().map(|&slot| (slot, coefs.next().expect("drift"))).collect();
                let drift = (!drift.is_empty()).then(|| form_of(drift));
                let controls = layout
                    .controls
                    .iter()
                    .map(|(j, cols)| {
                        let column = cols.iter().map(|&slot| (slot, coefs.next().expect("column"))).collect();
                        (form_of(column), dynamics[q].u_min()[*j] as f32, dynamics[q].u_max()[*j] as f32)
                    })
                    .collect();
                ModeTerms { drift, controls }
            })
            .collect();
        Ok(MinOverModes { axes, dissipation, forms, modes, max_speed: survey.max_speed })
    }

    /// Lines of `width` values of working memory `axis_pass` and `combine` need: `s_i` per slot,
    /// each linear form's value, and the running minimum over the modes.
    pub fn work_lines(&self) -> usize {
        self.axes.len() + self.forms.len() + 1
    }

    /// The derivatives along the axis of `slot`: adds its dissipation `a_i (p+ - p-) / (2 dx_i)`
    /// to `acc` and keeps `s_i = p- + p+` in `work` for `combine`. `here` indexes the line on the
    /// axes before the last; `acc` holds one SIMD-rounded line.
    #[inline(always)]
    pub fn axis_pass<S: Scheme, R: Real>(
        &self,
        slot: usize,
        stencil: &[&[f32]; 7],
        eps: f32,
        here: &[usize],
        acc: &mut [f32],
        work: &mut [f32],
    ) {
        let n = acc.len();
        let (s0, s1, s2, s3) = (&stencil[0][..n], &stencil[1][..n], &stencil[2][..n], &stencil[3][..n]);
        let (s4, s5, s6) = (&stencil[4][..n], &stencil[5][..n], &stencil[6][..n]);
        let psum = &mut work[slot * n..(slot + 1) * n];
        let coef = &self.dissipation[slot];
        let a = coef.line(here, n);
        let eps = R::splat(eps);
        for block in 0..n / R::N {
            let i = block * R::N;
            let v = [
                R::load(s0, i),
                R::load(s1, i),
                R::load(s2, i),
                R::load(s3, i),
                R::load(s4, i),
                R::load(s5, i),
                R::load(s6, i),
            ];
            let (left, right) = S::one_sided(v, eps);
            let d = if coef.along_last { R::load(a, i) } else { R::splat(a[0]) };
            (R::load(acc, i) + (right - left) * d).store(acc, i);
            (left + right).store(psum, i);
        }
    }

    /// After every axis's `axis_pass`: adds `min_q H_q` to `acc`.
    #[inline(always)]
    pub fn combine<R: Real>(&self, here: &[usize], acc: &mut [f32], work: &mut [f32]) {
        let n = acc.len();
        let (psums, rest) = work.split_at_mut(self.axes.len() * n);
        let (values, rest) = rest.split_at_mut(self.forms.len() * n);
        let low = &mut rest[..n];
        // Every distinct linear form once.
        for (form, out) in self.forms.iter().zip(values.chunks_exact_mut(n)) {
            for (k, (slot, coef)) in form.iter().enumerate() {
                let p = &psums[slot * n..(slot + 1) * n];
                if k == 0 {
                    product::<R, false>(out, p, coef, here);
                } else {
                    product::<R, true>(out, p, coef, here);
                }
            }
        }
        // Then each mode's H in one pass; the first goes into the running minimum, the last
        // one's minimum into `acc`.
        let values: &[f32] = values;
        let value = |k: usize, i: usize| R::load(&values[k * n..(k + 1) * n], i);
        let last = self.modes.len() - 1;
        for (q, mode) in self.modes.iter().enumerate() {
            for i in (0..n).step_by(R::N) {
                let mut h = match mode.drift {
                    Some(k) => value(k, i),
                    None => R::splat(0.0),
                };
                for &(k, lo, hi) in &mode.controls {
                    let s = value(k, i);
                    h = h + R::larger(s * R::splat(lo), s * R::splat(hi));
                }
                if q == 0 {
                    h.store(low, i);
                    continue;
                }
                let a = R::load(low, i);
                let m = R::if_less(h, a, h, a);
                if q == last {
                    (R::load(acc, i) + m).store(acc, i);
                } else {
                    m.store(low, i);
                }
            }
        }
    }
}

/// `out = p * c` along the line (`out += p * c` with `ADD`), `c` being the coefficient's values
/// on it.
#[inline(always)]
fn product<R: Real, const ADD: bool>(out: &mut [f32], p: &[f32], coef: &Coef, here: &[usize]) {
    let n = out.len();
    let c = coef.line(here, n);
    for i in (0..n).step_by(R::N) {
        let c = if coef.along_last { R::load(c, i) } else { R::splat(c[0]) };
        let term = R::load(p, i) * c;
        (if ADD { R::load(out, i) + term } else { term }).store(out, i);
    }
}
