//! Time stepping: one Euler stage of the numerical Hamiltonian over the whole grid, and the TVD
//! Runge-Kutta schemes (orders 1 to 3) built from it.
//!
//! Owns: the hot loop. The grid is cut into chunks of lines of the last (contiguous) axis, one
//! rayon task per chunk, each with its own preallocated scratch, so a stage allocates nothing.
//! Per line, every axis the dynamics move along gets seven aligned stencil slices (neighbour
//! lines, ghost lines at an edge, or shifted views of a padded copy for the last axis), so the
//! per-point loops have no boundary branches and vectorise. The Hamiltonian is one mode's
//! (`hamiltonian`, evaluated here) or the minimum over several modes' (`min_over`, which
//! evaluates its own line terms). It must not know about the dynamics' formulas, convergence or
//! reporting.

use rayon::prelude::*;

use super::derivatives::Scheme;
use super::hamiltonian::Hamiltonian;
#[cfg(target_arch = "x86_64")]
use super::lanes::Avx8;
use super::lanes::Real;
use super::lines::{fill_ghost, pad_line, Lines, Neighbour, TAIL};
use super::min_over::MinOverModes;
use crate::grid::MAX_AXES;

/// How a stage combines its Euler update `e = u + dt * rate(u)` with a previous value.
#[derive(Clone, Copy)]
pub(crate) enum Mix<'a> {
    /// `out = e`.
    Fresh,
    /// `out = keep * out + new * e` (the previous value is `out` itself).
    KeepOwn { keep: f32, new: f32 },
    /// `out = keep * other + new * e`.
    Keep { other: &'a [f32], keep: f32, new: f32 },
}

/// Per-task working memory, sized once per solve.
struct Scratch {
    /// The line of the last axis with three ghost cells on each side.
    padded: Vec<f32>,
    /// Up to seven ghost lines for the axis being differentiated.
    ghosts: Vec<f32>,
    /// Accumulated rate per point of the line.
    acc: Vec<f32>,
    /// `p- + p+` of the current axis, when some control acts along it.
    psum: Vec<f32>,
    /// `p · g_j` per control slot and point.
    sg: Vec<f32>,
    /// The working lines of a Hamiltonian minimised over modes (`MinOverModes::work_lines`).
    work: Vec<f32>,
    idx: [usize; MAX_AXES],
}

/// What every task of a stage reads; `H` is the Hamiltonian's coefficients.
struct StageArgs<'a, H> {
    lines: &'a Lines,
    ham: &'a H,
    eps: &'a [f32],
    u: &'a [f32],
    mix: Mix<'a>,
    dt: f32,
    target: Option<&'a [f32]>,
}

impl<H> Clone for StageArgs<'_, H> {
    fn clone(&self) -> Self {
        *self
    }
}

impl<H> Copy for StageArgs<'_, H> {}

/// The Hamiltonian a stepper evaluates.
enum Rates {
    /// One mode's dynamics.
    Mode(Hamiltonian),
    /// The minimum over several modes' (`min_over`).
    MinOver(MinOverModes),
}

/// The TVD Runge-Kutta stepper with its stage buffers.
pub(crate) struct Stepper {
    lines: Lines,
    rates: Rates,
    /// WENO regulariser per axis the Hamiltonian differentiates along (in its order), scaled to
    /// undivided differences.
    eps: Vec<f32>,
    lines_per_chunk: usize,
    scratch: Vec<Scratch>,
    order: usize,
    stage1: Vec<f32>,
    stage2: Vec<f32>,
    avx2: bool,
}

impl Stepper {
    /// Prepares a stepper of TVD-RK order `order` (1, 2 or 3) for grids of `lines`.
    pub fn new(lines: Lines, ham: Hamiltonian, spacing: &[f64], order: usize) -> Stepper {
        let axes: Vec<usize> = ham.axes.iter().map(|t| t.axis).collect();
        let slots = ham.shared_bounds.len();
        Stepper::with(lines, Rates::Mode(ham), &axes, slots, 0, spacing, order)
    }

    /// As `new`, for the Hamiltonian minimised over several modes.
    pub fn min_over(lines: Lines, modes: MinOverModes, spacing: &[f64], order: usize) -> Stepper {
        let axes = modes.axes.clone();
        let work = modes.work_lines();
        Stepper::with(lines, Rates::MinOver(modes), &axes, 0, work, spacing, order)
    }

    /// `axes`: the axes the Hamiltonian differentiates along, in its order; `slots` shared
    /// control lines and `work` working lines per task.
    fn with(
        lines: Lines,
        rates: Rates,
        axes: &[usize],
        slots: usize,
        work: usize,
        spacing: &[f64],
        order: usize,
    ) -> Stepper {
        let eps = axes.iter().map(|&k| (super::derivatives::WENO_EPS * spacing[k] * spacing[k]) as f32).collect();
        let width = lines.line_width();
        // Many more tasks than threads, so a thread that the OS pauses delays a stage little.
        let n_tasks = (16 * rayon::current_num_threads()).clamp(1, lines.n_lines);
        let lines_per_chunk = lines.n_lines.div_ceil(n_tasks);
        let n_chunks = lines.n_lines.div_ceil(lines_per_chunk);
        let scratch = (0..n_chunks)
            .map(|_| Scratch {
                padded: vec![0.0; width + 6],
                ghosts: vec![0.0; 7 * width],
                acc: vec![0.0; width],
                psum: vec![0.0; width],
                sg: vec![0.0; slots * width],
                work: vec![0.0; work * width],
                idx: [0; MAX_AXES],
            })
            .collect();
        let total = lines.n_lines * lines.line_len + TAIL;
        Stepper {
            eps,
            lines_per_chunk,
            scratch,
            order,
            stage1: vec![0.0; total],
            stage2: if order >= 3 { vec![0.0; total] } else { Vec::new() },
            avx2: detect_avx2(),
            lines,
            rates,
        }
    }

    /// Euler stages per step.
    pub fn stages(&self) -> usize {
        self.order
    }

    /// Advances `v` by one TVD-RK step of length `dt` in backward time, then applies
    /// `v <- min(v, target)`. `v` holds the grid's values followed by `TAIL` spare ones.
    pub fn step<S: Scheme>(&mut self, v: &mut Vec<f32>, dt: f32, target: &[f32]) {
        match self.order {
            1 => {
                let mut out = std::mem::take(&mut self.stage1);
                self.stage::<S>(v, &mut out, Mix::Fresh, dt, Some(target));
                std::mem::swap(v, &mut out);
                self.stage1 = out;
            }
            2 => {
                let mut s1 = std::mem::take(&mut self.stage1);
                self.stage::<S>(v, &mut s1, Mix::Fresh, dt, None);
                self.stage::<S>(&s1, v, Mix::KeepOwn { keep: 0.5, new: 0.5 }, dt, Some(target));
                self.stage1 = s1;
            }
            _ => {
                let mut s1 = std::mem::take(&mut self.stage1);
                let mut s2 = std::mem::take(&mut self.stage2);
                self.stage::<S>(v, &mut s1, Mix::Fresh, dt, None);
                self.stage::<S>(&s1, &mut s2, Mix::Keep { other: &v[..], keep: 0.75, new: 0.25 }, dt, None);
                self.stage::<S>(&s2, v, Mix::KeepOwn { keep: 1.0 / 3.0, new: 2.0 / 3.0 }, dt, Some(target));
                self.stage1 = s1;
                self.stage2 = s2;
            }
        }
    }

    /// One Euler stage over the grid: `out = mix(u + dt * rate(u))`, then `min(out, target)`.
    fn stage<S: Scheme>(&mut self, u: &[f32], out: &mut [f32], mix: Mix, dt: f32, target: Option<&[f32]>) {
        let lpc = self.lines_per_chunk;
        let chunk = lpc * self.lines.line_len;
        let out = &mut out[..self.lines.n_lines * self.lines.line_len];
        let avx2 = self.avx2;
        let tasks = out.par_chunks_mut(chunk).zip(self.scratch.par_iter_mut()).enumerate();
        match &self.rates {
            Rates::Mode(ham) => {
                let args = StageArgs { lines: &self.lines, ham, eps: &self.eps, u, mix, dt, target };
                tasks.for_each(|(c, (o, sc))| {
                    #[cfg(target_arch = "x86_64")]
                    if avx2 {
                        // SAFETY: `avx2` is true only when the running CPU reports AVX2 support.
                        unsafe { chunk_avx2::<S>(&args, c * lpc, o, sc) };
                        return;
                    }
                    let _ = avx2;
                    chunk_body::<S, f32>(&args, c * lpc, o, sc);
                });
            }
            Rates::MinOver(modes) => {
                let args = StageArgs { lines: &self.lines, ham: modes, eps: &self.eps, u, mix, dt, target };
                tasks.for_each(|(c, (o, sc))| {
                    #[cfg(target_arch = "x86_64")]
                    if avx2 {
                        // SAFETY: as above.
                        unsafe { chunk_min_over_avx2::<S>(&args, c * lpc, o, sc) };
                        return;
                    }
                    let _ = avx2;
                    chunk_min_over::<S, f32>(&args, c * lpc, o, sc);
                });
            }
        }
    }
}

fn detect_avx2() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::is_x86_feature_detected!("avx2")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// The chunk kernel compiled for AVX2 (eight `f32` lanes).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn chunk_avx2<S: Scheme>(args: &StageArgs<Hamiltonian>, first_line: usize, out: &mut [f32], sc: &mut Scratch) {
    chunk_body::<S, Avx8>(args, first_line, out, sc);
}

/// `chunk_min_over` compiled for AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn chunk_min_over_avx2<S: Scheme>(
    args: &StageArgs<MinOverModes>,
    first_line: usize,
    out: &mut [f32],
    sc: &mut Scratch,
) {
    chunk_min_over::<S, Avx8>(args, first_line, out, sc);
}

/// What an axis pass does besides adding its Lax-Friedrichs terms.
const PLAIN: u8 = 0;
/// ... also adds the term of the control this axis owns.
const OWN: u8 = 1;
/// ... also stores `p- + p+` for the shared controls.
const SUM: u8 = 2;

/// One task of a stage: the lines `first_line..` whose outputs are `out`.
#[inline(always)]
fn chunk_body<S: Scheme, R: Real>(args: &StageArgs<Hamiltonian>, first_line: usize, out: &mut [f32], sc: &mut Scratch) {
    let StageArgs { lines, ham, eps, u, mix, dt, target } = *args;
    let len = lines.line_len;
    // Every per-point loop but the last runs over whole SIMD widths; the arrays it reads have spare
    // elements beyond the grid (`TAIL`), and what it computes for them is never stored.
    let width = lines.line_width();
    let last = lines.ndim() - 1;
    let Scratch { padded, ghosts, acc, psum, sg, idx, .. } = sc;
    let acc = &mut acc[..width];
    let psum = &mut psum[..width];
    lines.line_index(first_line, idx);
    for (li, o) in out.chunks_exact_mut(len).enumerate() {
        let base = (first_line + li) * len;
        if li > 0 {
            lines.advance(idx);
        }
        for i in (0..width).step_by(R::N) {
            R::splat(0.0).store(acc, i);
        }
        if !ham.shared_bounds.is_empty() {
            sg.fill(0.0);
        }
        for (ai, terms) in ham.axes.iter().enumerate() {
            let k = terms.axis;
            let stencil = stencil::<S, R>(lines, u, k, base, idx, padded, ghosts);
            let here = &idx[..last];
            let terms_at = Terms {
                plus: terms.plus.line(here, width),
                minus: terms.minus.line(here, width),
                own: terms.own.as_ref().map(|(g, lo, hi)| (g.line(here, width), *lo, *hi)),
            };
            let ctl = if terms.own.is_some() {
                OWN
            } else if terms.shared.is_empty() {
                PLAIN
            } else {
                SUM
            };
            let e = eps[ai];
            match (terms.line_constant, ctl) {
                (true, PLAIN) => axis_pass::<S, R, true, PLAIN>(&stencil, e, &terms_at, acc, psum),
                (true, OWN) => axis_pass::<S, R, true, OWN>(&stencil, e, &terms_at, acc, psum),
                (true, _) => axis_pass::<S, R, true, SUM>(&stencil, e, &terms_at, acc, psum),
                (false, PLAIN) => axis_pass::<S, R, false, PLAIN>(&stencil, e, &terms_at, acc, psum),
                (false, OWN) => axis_pass::<S, R, false, OWN>(&stencil, e, &terms_at, acc, psum),
                (false, _) => axis_pass::<S, R, false, SUM>(&stencil, e, &terms_at, acc, psum),
            }
            for (slot, column) in &terms.shared {
                let gc = column.line(here, width);
                let s = &mut sg[slot * width..(slot + 1) * width];
                if column.along_last {
                    for i in 0..width {
                        s[i] += psum[i] * gc[i];
                    }
                } else {
                    let g = gc[0];
                    for i in 0..width {
                        s[i] += psum[i] * g;
                    }
                }
            }
        }
        for (slot, &(lo, hi)) in ham.shared_bounds.iter().enumerate() {
            let s = &sg[slot * width..(slot + 1) * width];
            for i in 0..width {
                let a = s[i] * lo;
                let b = s[i] * hi;
                acc[i] += if a > b { a } else { b };
            }
        }
        finish_line(o, u, base, acc, mix, dt, target);
    }
}

/// One task of a stage for the Hamiltonian minimised over modes: the lines `first_line..` whose
/// outputs are `out`.
#[inline(always)]
fn chunk_min_over<S: Scheme, R: Real>(
    args: &StageArgs<MinOverModes>,
    first_line: usize,
    out: &mut [f32],
    sc: &mut Scratch,
) {
    let StageArgs { lines, ham: modes, eps, u, mix, dt, target } = *args;
    let len = lines.line_len;
    let width = lines.line_width();
    let last = lines.ndim() - 1;
    let Scratch { padded, ghosts, acc, work, idx, .. } = sc;
    let acc = &mut acc[..width];
    lines.line_index(first_line, idx);
    for (li, o) in out.chunks_exact_mut(len).enumerate() {
        let base = (first_line + li) * len;
        if li > 0 {
            lines.advance(idx);
        }
        for i in (0..width).step_by(R::N) {
            R::splat(0.0).store(acc, i);
        }
        for (slot, &k) in modes.axes.iter().enumerate() {
            let stencil = stencil::<S, R>(lines, u, k, base, idx, padded, ghosts);
            modes.axis_pass::<S, R>(slot, &stencil, eps[slot], &idx[..last], acc, work);
        }
        modes.combine::<R>(&idx[..last], acc, work);
        finish_line(o, u, base, acc, mix, dt, target);
    }
}

/// The seven values around every point of the line starting at `base` along axis `k`, as
/// `width`-long slices: shifted views of a padded copy for the last axis, neighbour lines away
/// from an edge, ghost lines at one. `idx` indexes the line on the axes before the last.
#[inline(always)]
fn stencil<'a, S: Scheme, R: Real>(
    lines: &Lines,
    u: &'a [f32],
    k: usize,
    base: usize,
    idx: &[usize],
    padded: &'a mut [f32],
    ghosts: &'a mut [f32],
) -> [&'a [f32]; 7] {
    let len = lines.line_len;
    let width = lines.line_width();
    let last = lines.ndim() - 1;
    if k == last {
        // The line and the spare values after it (`TAIL`), then its ghost cells.
        let line = &u[base..base + width];
        for i in (0..width).step_by(R::N) {
            R::load(line, i).store(&mut padded[3..], i);
        }
        pad_line(padded, len, S::PAD, lines.periodic[k]);
        let p: &'a [f32] = padded;
        [
            &p[0..width],
            &p[1..1 + width],
            &p[2..2 + width],
            &p[3..3 + width],
            &p[4..4 + width],
            &p[5..5 + width],
            &p[6..6 + width],
        ]
    } else if idx[k] >= S::PAD && idx[k] + S::PAD < lines.shape[k] {
        // Away from the edges of axis k every neighbour line is in the grid.
        let stride = lines.strides[k] as isize;
        let at = |off: isize| -> &'a [f32] {
            let b = if off.unsigned_abs() <= S::PAD { (base as isize + off * stride) as usize } else { base };
            &u[b..b + width]
        };
        [at(-3), at(-2), at(-1), at(0), at(1), at(2), at(3)]
    } else {
        let mut src = [Neighbour::Line(base); 7];
        for off in 1..=S::PAD {
            src[3 - off] = lines.neighbour(k, idx[k], base, -(off as isize));
            src[3 + off] = lines.neighbour(k, idx[k], base, off as isize);
        }
        for (s, n) in src.iter().enumerate() {
            if let Neighbour::Ghost { edge, inner, cells } = *n {
                let (e, i) = (&u[edge..edge + width], &u[inner..inner + width]);
                fill_ghost(&mut ghosts[s * width..(s + 1) * width], e, i, cells);
            }
        }
        let g: &'a [f32] = ghosts;
        let pick = |s: usize| -> &'a [f32] {
            match src[s] {
                Neighbour::Line(b) => &u[b..b + width],
                Neighbour::Ghost { .. } => &g[s * width..(s + 1) * width],
            }
        };
        [pick(0), pick(1), pick(2), pick(3), pick(4), pick(5), pick(6)]
    }
}

/// Writes one line of a stage's output `o` from the rates `acc` of the line starting at `base`:
/// the Euler update of `u`, mixed as `mix` says, then `min(o, target)` when there is a target.
#[inline(always)]
fn finish_line(o: &mut [f32], u: &[f32], base: usize, acc: &[f32], mix: Mix, dt: f32, target: Option<&[f32]>) {
    let len = o.len();
    let uu = &u[base..base + len];
    let acc = &acc[..len];
    let t = target.map(|t| &t[base..base + len]);
    match (mix, t) {
        (Mix::Fresh, None) => finish::<false>(o, uu, acc, dt, &[], 0.0, 1.0, &[]),
        (Mix::Fresh, Some(t)) => finish::<true>(o, uu, acc, dt, &[], 0.0, 1.0, t),
        (Mix::KeepOwn { keep, new }, None) => finish_own::<false>(o, uu, acc, dt, keep, new, &[]),
        (Mix::KeepOwn { keep, new }, Some(t)) => finish_own::<true>(o, uu, acc, dt, keep, new, t),
        (Mix::Keep { other, keep, new }, None) => {
            finish::<false>(o, uu, acc, dt, &other[base..base + len], keep, new, &[])
        }
        (Mix::Keep { other, keep, new }, Some(t)) => {
            finish::<true>(o, uu, acc, dt, &other[base..base + len], keep, new, t)
        }
    }
}

/// `o = keep * w + new * (u + dt * rate)` (`w` empty: `o = u + dt * rate`), then `min(o, t)` when
/// `TARGET`.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn finish<const TARGET: bool>(
    o: &mut [f32],
    u: &[f32],
    rate: &[f32],
    dt: f32,
    w: &[f32],
    keep: f32,
    new: f32,
    t: &[f32],
) {
    let n = o.len();
    let (u, rate) = (&u[..n], &rate[..n]);
    let t = if TARGET { &t[..n] } else { t };
    if w.is_empty() {
        for i in 0..n {
            let e = u[i] + dt * rate[i];
            o[i] = if TARGET && t[i] < e { t[i] } else { e };
        }
    } else {
        let w = &w[..n];
        for i in 0..n {
            let e = keep * w[i] + new * (u[i] + dt * rate[i]);
            o[i] = if TARGET && t[i] < e { t[i] } else { e };
        }
    }
}

/// `o = keep * o + new * (u + dt * rate)`, then `min(o, t)` when `TARGET`.
#[inline(always)]
fn finish_own<const TARGET: bool>(o: &mut [f32], u: &[f32], rate: &[f32], dt: f32, keep: f32, new: f32, t: &[f32]) {
    let n = o.len();
    let (u, rate) = (&u[..n], &rate[..n]);
    let t = if TARGET { &t[..n] } else { t };
    for i in 0..n {
        let e = keep * o[i] + new * (u[i] + dt * rate[i]);
        o[i] = if TARGET && t[i] < e { t[i] } else { e };
    }
}

/// One axis's coefficients along the current line: `width` values each, or one value each when
/// the axis is line-constant.
struct Terms<'a> {
    plus: &'a [f32],
    minus: &'a [f32],
    own: Option<(&'a [f32], f32, f32)>,
}

/// Adds one axis's Lax-Friedrichs terms to `acc`; with `OWN` also the term of the control this
/// axis owns, with `SUM` it stores `p- + p+` in `psum`. `CONST`: the coefficients are the same
/// along the whole line.
#[inline(always)]
fn axis_pass<S: Scheme, R: Real, const CONST: bool, const CTL: u8>(
    stencil: &[&[f32]; 7],
    eps: f32,
    terms: &Terms,
    acc: &mut [f32],
    psum: &mut [f32],
) {
    let n = acc.len();
    let (s0, s1, s2, s3) = (&stencil[0][..n], &stencil[1][..n], &stencil[2][..n], &stencil[3][..n]);
    let (s4, s5, s6) = (&stencil[4][..n], &stencil[5][..n], &stencil[6][..n]);
    let psum = &mut psum[..n];
    let (g_all, lo, hi) = terms.own.unwrap_or((terms.plus, 0.0, 0.0));
    // Line constants, and the per-point arrays (empty when constant, so never indexed).
    let (plus_c, minus_c, g_c) = (terms.plus[0], terms.minus[0], g_all[0]);
    let (plus, minus, g) =
        if CONST { (&[][..], &[][..], &[][..]) } else { (&terms.plus[..n], &terms.minus[..n], &g_all[..n]) };
    // `n` is a multiple of `LANES`: whole SIMD blocks, no scalar remainder.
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
        let (p, m) = if CONST { (R::splat(plus_c), R::splat(minus_c)) } else { (R::load(plus, i), R::load(minus, i)) };
        let mut rate = right * p + left * m;
        if CTL == OWN {
            let s = (left + right) * if CONST { R::splat(g_c) } else { R::load(g, i) };
            rate = rate + R::larger(s * R::splat(lo), s * R::splat(hi));
        }
        if CTL == SUM {
            (left + right).store(psum, i);
        }
        (R::load(acc, i) + rate).store(acc, i);
    }
}
