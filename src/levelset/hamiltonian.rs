//! The Lax-Friedrichs numerical Hamiltonian, prepared once per solve.
//!
//! Owns: evaluating the control-affine dynamics at every grid node (in parallel, at setup: one
//! pass to check them and learn their structure, one to fill the arrays), and storing what the
//! time stepper needs as contiguous `f32` arrays per axis:
//!
//! ```text
//! rate(x) = sum_i [ p+_i (f_i + a_i) / (2 dx_i) + p-_i (f_i - a_i) / (2 dx_i) ]
//!         + sum_j max(s_j u_min_j, s_j u_max_j),   s_j = sum_i (p-_i + p+_i) g_ij / (2 dx_i)
//! a_i(x)  = |f_i(x)| + sum_j |g_ij(x)| max(|u_min_j|, |u_max_j|)
//! ```
//!
//! with `p-`, `p+` the undivided one-sided differences. This is `H(x, (p- + p+)/2) + sum_i a_i
//! (p+_i - p-_i)/2`, the rate of change of B in backward time (hj_reachability's signed
//! Lax-Friedrichs Hamiltonian). Axes the dynamics never move along and control columns that are
//! zero everywhere are dropped, which changes no value; a control acting along one axis only is
//! folded into that axis's pass; and each array is stored only along the axes it varies on, so a
//! line of the last axis often sees constants. It must not know about schemes or time.

// Loops index several arrays at the same position on purpose.
#![allow(clippy::needless_range_loop)]

use rayon::prelude::*;

use super::lines::TAIL;
use super::{ControlAffine, SolveError};
use crate::grid::{Grid, MAX_AXES};

/// A coefficient array, stored only along the axes it varies on (dynamics often depend on a few
/// states: the ACC's on the speed alone), with `TAIL` spare zeros.
#[derive(Debug, PartialEq)]
pub(crate) struct Coef {
    data: Vec<f32>,
    /// Element strides per axis, 0 on the axes it does not vary along.
    strides: [usize; MAX_AXES],
    /// Whether it varies along the last (contiguous) axis.
    pub along_last: bool,
}

impl Coef {
    /// Compresses a full C-order array on a grid of `shape`; with `along_last` it keeps every value
    /// along the last axis even where they are all the same.
    pub(super) fn compress(shape: &[usize], full: &[f32], along_last: bool) -> Coef {
        let n = shape.len();
        let mut full_strides = [0usize; MAX_AXES];
        let mut s = 1;
        for k in (0..n).rev() {
            full_strides[k] = s;
            s *= shape[k];
        }
        let varies: Vec<bool> = (0..n)
            .map(|k| {
                let (stride, size) = (full_strides[k], shape[k]);
                (along_last && k == n - 1)
                    || full.par_iter().enumerate().any(|(p, &v)| (p / stride) % size > 0 && v != full[p - stride])
            })
            .collect();
        let mut strides = [0usize; MAX_AXES];
        let mut count = 1;
        for k in (0..n).rev() {
            if varies[k] {
                strides[k] = count;
                count *= shape[k];
            }
        }
        let mut data = vec![0f32; count + TAIL];
        data[..count].par_iter_mut().enumerate().for_each(|(c, slot)| {
            // The full index of the compressed element c (index 0 on the axes it does not vary on).
            let mut p = 0;
            let mut rest = c;
            for k in 0..n {
                if varies[k] {
                    p += rest / strides[k] * full_strides[k];
                    rest %= strides[k];
                }
            }
            *slot = full[p];
        });
        Coef { data, strides, along_last: varies[n - 1] }
    }

    /// The coefficients along the line whose indices on the axes before the last are `idx`:
    /// `width` values when it varies along the last axis, else the line's single value.
    #[inline(always)]
    pub fn line(&self, idx: &[usize], width: usize) -> &[f32] {
        let mut off = 0;
        for (i, s) in idx.iter().zip(&self.strides) {
            off += i * s;
        }
        if self.along_last {
            &self.data[off..off + width]
        } else {
            &self.data[off..off + 1]
        }
    }
}

/// The coefficients of one axis the dynamics move along.
#[derive(Debug)]
pub(crate) struct AxisTerms {
    /// Which grid axis.
    pub axis: usize,
    /// `(f_i + a_i) / (2 dx_i)` per node.
    pub plus: Coef,
    /// `(f_i - a_i) / (2 dx_i)` per node.
    pub minus: Coef,
    /// A control that acts along this axis only: `g_ij / (2 dx_i)` per node and its bounds. Its
    /// term `max(s u_min, s u_max)` needs no other axis and is folded into this axis's pass.
    pub own: Option<(Coef, f32, f32)>,
    /// `(shared slot, g_ij / (2 dx_i) per node)` for the other controls acting along this axis.
    pub shared: Vec<(usize, Coef)>,
    /// None of this axis's coefficients varies along the last axis: each line sees constants.
    pub line_constant: bool,
}

/// Everything the stepper needs to evaluate the numerical Hamiltonian.
#[derive(Debug)]
pub(crate) struct Hamiltonian {
    pub axes: Vec<AxisTerms>,
    /// `(u_min_j, u_max_j)` per shared slot: the controls acting along several axes (or along an
    /// axis together with other controls), whose `p · g_j` is summed over axes first.
    pub shared_bounds: Vec<(f32, f32)>,
    /// `max_x sum_i a_i(x) / dx_i`, the CFL bound's denominator.
    pub max_speed: f64,
}

/// Points evaluated per parallel task during setup.
pub(super) const SETUP_CHUNK: usize = 2048;

/// What the first pass over the dynamics learns.
struct Survey {
    first_bad: Option<(usize, &'static str)>,
    max_speed: f64,
    /// `moves[i]`: `f_i` or some `g_ij` is non-zero somewhere.
    moves: [bool; MAX_AXES],
    /// `acts[i * m + j]`: `g_ij` is non-zero somewhere.
    acts: Vec<bool>,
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
        for (a, b) in self.acts.iter_mut().zip(other.acts) {
            *a |= b;
        }
        self
    }
}

/// Whether `x` survives conversion to a finite `f32`.
pub(super) fn finite_f32(x: f64) -> bool {
    x.is_finite() && x.abs() <= f32::MAX as f64
}

impl Hamiltonian {
    /// Evaluates the dynamics on the grid and prepares the coefficients. The caller has checked
    /// the dimensions and the control bounds.
    pub fn build(grid: &Grid, dynamics: &dyn ControlAffine) -> Result<Hamiltonian, SolveError> {
        let n = grid.ndim();
        let m = dynamics.n_controls();
        let len = grid.len();
        let spacing = grid.spacings();
        let u_min = dynamics.u_min();
        let u_max = dynamics.u_max();
        let reach: Vec<f64> = (0..m).map(|j| u_min[j].abs().max(u_max[j].abs())).collect();
        let n_chunks = len.div_ceil(SETUP_CHUNK);

        // Pass 1: check every value, find the structure and the largest speed.
        let empty = || Survey { first_bad: None, max_speed: 0.0, moves: [false; MAX_AXES], acts: vec![false; n * m] };
        let survey = (0..n_chunks)
            .into_par_iter()
            .map(|c| {
                let mut s = empty();
                let mut x = [0f64; MAX_AXES];
                let mut f = [0f64; MAX_AXES];
                let mut g = vec![0f64; n * m];
                for p in c * SETUP_CHUNK..((c + 1) * SETUP_CHUNK).min(len) {
                    grid.point(p, &mut x[..n]);
                    f[..n].fill(0.0);
                    g.fill(0.0);
                    dynamics.eval(&x[..n], &mut f[..n], &mut g);
                    let bad = if !f[..n].iter().all(|&v| finite_f32(v)) {
                        Some("f")
                    } else if !g.iter().all(|&v| finite_f32(v)) {
                        Some("g")
                    } else {
                        None
                    };
                    if let Some(what) = bad {
                        s.first_bad = Some((p, what));
                        break;
                    }
                    let mut speed = 0.0;
                    for i in 0..n {
                        let mut a = f[i].abs();
                        for j in 0..m {
                            a += g[i * m + j].abs() * reach[j];
                            // A column with a zero control box contributes nothing to H.
                            s.acts[i * m + j] |= g[i * m + j] != 0.0 && reach[j] != 0.0;
                        }
                        s.moves[i] |= a != 0.0;
                        speed += a / spacing[i];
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

        // Sort the acting controls into ones owned by a single axis and shared ones.
        let columns = |i: usize| -> Vec<usize> { (0..m).filter(|&j| survey.acts[i * m + j]).collect() };
        let axes_of = |j: usize| (0..n).filter(|&i| survey.acts[i * m + j]).count();
        let mut slot_of = vec![usize::MAX; m];
        let mut shared_bounds = Vec::new();
        // The columns of each moving axis: (axis, owned column, shared columns).
        let mut layout: Vec<(usize, Option<usize>, Vec<usize>)> = Vec::new();
        for i in (0..n).filter(|&i| survey.moves[i]) {
            let cols = columns(i);
            if cols.len() == 1 && axes_of(cols[0]) == 1 {
                layout.push((i, Some(cols[0]), Vec::new()));
            } else {
                for &j in &cols {
                    if slot_of[j] == usize::MAX {
                        slot_of[j] = shared_bounds.len();
                        shared_bounds.push((u_min[j] as f32, u_max[j] as f32));
                    }
                }
                layout.push((i, None, cols));
            }
        }
        // Full arrays per axis, in the order: plus, minus, the owned column, the shared columns.
        let mut full: Vec<Vec<Vec<f32>>> = layout
            .iter()
            .map(|(_, own, shared)| vec![vec![0f32; len]; 2 + own.iter().count() + shared.len()])
            .collect();

        // Pass 2: fill the arrays, chunk by chunk. Each task receives its chunk of every array, in
        // the order: per axis, plus, minus, the owned column, the shared columns.
        let mut tasks: Vec<Vec<&mut [f32]>> = (0..n_chunks).map(|_| Vec::new()).collect();
        for array in full.iter_mut().flatten() {
            for (t, c) in tasks.iter_mut().zip(array.chunks_mut(SETUP_CHUNK)) {
                t.push(c);
            }
        }
        tasks.into_par_iter().enumerate().for_each(|(c, mut slices)| {
            let mut x = [0f64; MAX_AXES];
            let mut f = [0f64; MAX_AXES];
            let mut g = vec![0f64; n * m];
            let start = c * SETUP_CHUNK;
            let count = slices.first().map_or(0, |s| s.len());
            for k in 0..count {
                grid.point(start + k, &mut x[..n]);
                f[..n].fill(0.0);
                g.fill(0.0);
                dynamics.eval(&x[..n], &mut f[..n], &mut g);
                let mut s = 0;
                for (i, own, shared) in &layout {
                    let i = *i;
                    let mut a = f[i].abs();
                    for j in 0..m {
                        a += g[i * m + j].abs() * reach[j];
                    }
                    let half = 0.5 / spacing[i];
                    slices[s][k] = ((f[i] + a) * half) as f32;
                    slices[s + 1][k] = ((f[i] - a) * half) as f32;
                    s += 2;
                    for &j in own.iter().chain(shared) {
                        slices[s][k] = (g[i * m + j] * half) as f32;
                        s += 1;
                    }
                }
            }
        });
        let shape = grid.shape();
        let axes = layout
            .iter()
            .zip(full)
            .map(|((i, own, shared), arrays)| {
                let mut coefs: Vec<Coef> = arrays.iter().map(|a| Coef::compress(shape, a, false)).collect();
                let line_constant = coefs.iter().all(|c| !c.along_last);
                // The stepper reads plus, minus and the owned column either all as line constants
                // or all per point, so where one of this axis's coefficients varies along the last
                // axis the other two keep every value (a constant `g` with a varying `f` did index
                // past a one-value line). Shared columns are read per column.
                let per_line = 2 + own.iter().count();
                if !line_constant {
                    for (c, a) in coefs.iter_mut().zip(&arrays).take(per_line) {
                        if !c.along_last {
                            *c = Coef::compress(shape, a, true);
                        }
                    }
                }
                let mut coefs = coefs.into_iter();
                let plus = coefs.next().expect("plus");
                let minus = coefs.next().expect("minus");
                let own = own.map(|j| (coefs.next().expect("own"), u_min[j] as f32, u_max[j] as f32));
                let shared: Vec<(usize, Coef)> =
                    shared.iter().map(|&j| (slot_of[j], coefs.next().expect("shared"))).collect();
                AxisTerms { axis: *i, plus, minus, own, shared, line_constant }
            })
            .collect();
        Ok(Hamiltonian { axes, shared_bounds, max_speed: survey.max_speed })
    }
}
