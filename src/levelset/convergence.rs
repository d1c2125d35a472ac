//! The convergence rule of docs/method.md, checked once per second of backward time.
//!
//! A solve has converged when its zero level has stopped moving: over each of the last
//! `STABLE_SECONDS` checked seconds, at most `tolerance` times the points on the zero level changed
//! sign (none on a grid whose zero level has fewer than `1 / tolerance` points), and the largest change of B among the points within
//! two cells of the zero level over the last second is below `tolerance` times the value's scale
//! (the largest `|target|` on the grid, so that the rule reads the same in metres or millimetres).
//! Far-field drift, which an extrapolated edge keeps up forever, does not count: the sets a solve
//! computes are its signs, and near the zero level is where they are decided.
//!
//! Owns: one snapshot of the values at the previous check and the comparison with it: how many
//! grid points changed sign, and the largest change among points within two cells (Chebyshev
//! distance) of the current zero level. The zero level is the set of points whose sign (`B >= 0`)
//! differs from a face neighbour's (periodic axes wrap). It must not know about schemes or dynamics.

// Loops index several arrays at the same position on purpose.
#![allow(clippy::needless_range_loop)]

use rayon::prelude::*;

use super::lines::Lines;

/// How far from the zero level (in cells, Chebyshev) a change still counts.
const NEAR_CELLS: isize = 2;
/// Points per parallel task.
const CHUNK: usize = 8192;

/// Checked seconds in a row without a sign change before a solve may stop.
pub(crate) const STABLE_SECONDS: usize = 2;

/// The value's scale: the largest `|target|` on the grid (1 when the target is zero everywhere).
pub(crate) fn value_scale(target: &[f32]) -> f64 {
    let m = target.par_iter().map(|v| v.abs()).reduce(|| 0.0, f32::max) as f64;
    if m > 0.0 && m.is_finite() {
        m
    } else {
        1.0
    }
}

/// Whether a check's sign changes leave the zero level still, within `tolerance`: at most
/// `tolerance` times its points (rounded down) changed sign.
pub(crate) fn still(check: &Check, tolerance: f64) -> bool {
    check.sign_changes <= allowed(check, tolerance)
}

/// The sign changes a check may have with the zero level still.
pub(crate) fn allowed(check: &Check, tolerance: f64) -> usize {
    (tolerance * check.zero_level as f64).floor() as usize
}

/// Whether a solve whose zero level has been stable for `stable` checked seconds, and whose last
/// residual is `residual`, has converged under `threshold`.
pub(crate) fn converged(stable: usize, residual: f64, threshold: f64) -> bool {
    stable >= STABLE_SECONDS && residual <= threshold
}

/// The outcome of one check.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Check {
    pub sign_changes: usize,
    /// Points on the zero level (a sign differs from a face neighbour's).
    pub zero_level: usize,
    /// Largest `|B - B_previous|` near the zero level (0 when there is no zero level).
    pub residual: f64,
}

/// The snapshot and the masks used by the checks, allocated once per solve.
pub(crate) struct Monitor {
    snapshot: Vec<f32>,
    near: Vec<u8>,
    tmp: Vec<u8>,
}

impl Monitor {
    pub fn new(initial: &[f32]) -> Monitor {
        Monitor::from_snapshot(initial.to_vec())
    }

    /// A monitor whose previous check saw `snapshot` (a solve resumed from a checkpoint).
    pub fn from_snapshot(snapshot: Vec<f32>) -> Monitor {
        let n = snapshot.len();
        Monitor { snapshot, near: vec![0; n], tmp: vec![0; n] }
    }

    /// The values at the previous check.
    pub fn snapshot(&self) -> &[f32] {
        &self.snapshot
    }

    /// Compares `values` with the previous snapshot and makes `values` the new one. Returns the
    /// flat index of the first non-finite value instead, if there is one.
    pub fn check(&mut self, lines: &Lines, values: &[f32]) -> Result<Check, usize> {
        let zero_level = near_zero_level(lines, values, &mut self.near, &mut self.tmp);
        let (sign_changes, residual, finite) = values
            .par_chunks(CHUNK)
            .zip(self.snapshot.par_chunks(CHUNK))
            .zip(self.near.par_chunks(CHUNK))
            .map(|((v, s), near)| {
                let mut changes = 0usize;
                let mut worst = 0f32;
                let mut finite = true;
                for ((&a, &b), &n) in v.iter().zip(s).zip(near) {
                    finite &= a.is_finite();
                    changes += usize::from((a >= 0.0) != (b >= 0.0));
                    if n != 0 {
                        worst = worst.max((a - b).abs());
                    }
                }
                (changes, worst, finite)
            })
            .reduce(|| (0, 0.0, true), |x, y| (x.0 + y.0, x.1.max(y.1), x.2 && y.2));
        if !finite {
            return Err(values.par_iter().position_first(|v| !v.is_finite()).unwrap_or(0));
        }
        self.snapshot.copy_from_slice(values);
        Ok(Check { sign_changes, zero_level, residual: residual as f64 })
    }
}

/// Marks in `near` the points within `NEAR_CELLS` (Chebyshev) of the zero level of `values`;
/// `tmp` is working space of the same length; returns how many points lie on the zero level
/// itself. Works line by line (lines of the last axis), so the inner loops are contiguous.
pub(crate) fn near_zero_level(lines: &Lines, values: &[f32], near: &mut Vec<u8>, tmp: &mut Vec<u8>) -> usize {
    let len = lines.line_len;
    let last = lines.ndim() - 1;
    // The zero level: a sign differs from a face neighbour.
    near.par_chunks_mut(len).enumerate().for_each(|(line, out)| {
        let base = line * len;
        let v = &values[base..base + len];
        out.fill(0);
        for k in 0..last {
            for off in [-1isize, 1] {
                if let Some(b) = neighbour_line(lines, k, line, off) {
                    let w = &values[b..b + len];
                    for i in 0..len {
                        out[i] |= u8::from((v[i] >= 0.0) != (w[i] >= 0.0));
                    }
                }
            }
        }
        for i in 0..len {
            for off in [-1isize, 1] {
                if let Some(r) = within_line(lines.periodic[last], len, i, off) {
                    out[i] |= u8::from((v[i] >= 0.0) != (v[r] >= 0.0));
                }
            }
        }
    });
    let on_level = near.par_iter().filter(|&&b| b != 0).count();
    // A Chebyshev ball is a box: dilate along each axis in turn.
    for k in 0..=last {
        let src: &[u8] = near;
        tmp.par_chunks_mut(len).enumerate().for_each(|(line, out)| {
            let base = line * len;
            out.copy_from_slice(&src[base..base + len]);
            for off in (1..=NEAR_CELLS).flat_map(|o| [-o, o]) {
                if k < last {
                    if let Some(b) = neighbour_line(lines, k, line, off) {
                        let w = &src[b..b + len];
                        for i in 0..len {
                            out[i] |= w[i];
                        }
                    }
                } else {
                    let row = &src[base..base + len];
                    for i in 0..len {
                        if let Some(r) = within_line(lines.periodic[last], len, i, off) {
                            out[i] |= row[r];
                        }
                    }
                }
            }
        });
        std::mem::swap(near, tmp);
    }
    on_level
}

/// The first flat index of the line `off` lines away from `line` along axis `k` (not the last):
/// wrapped on a periodic axis, `None` beyond the edge of another.
fn neighbour_line(lines: &Lines, k: usize, line: usize, off: isize) -> Option<usize> {
    let base = line * lines.line_len;
    let s = lines.strides[k];
    let size = lines.shape[k] as isize;
    let j = ((base / s) % lines.shape[k]) as isize;
    let t = j + off;
    if (0..size).contains(&t) {
        Some((base as isize + off * s as isize) as usize)
    } else if lines.periodic[k] {
        Some((base as isize + (t.rem_euclid(size) - j) * s as isize) as usize)
    } else {
        None
    }
}

/// The index `off` points from `i` on a line of `len` points.
#[inline]
fn within_line(periodic: bool, len: usize, i: usize, off: isize) -> Option<usize> {
    let t = i as isize + off;
    if (0..len as isize).contains(&t) {
        Some(t as usize)
    } else if periodic {
        Some(t.rem_euclid(len as isize) as usize)
    } else {
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::{Axis, Grid};

    #[test]
    fn near_band_is_two_cells_wide_around_the_sign_change() {
        let g = Grid::new(vec![Axis { lo: 0.0, hi: 1.0, points: 12, periodic: false }; 2], 1000).unwrap();
        let lines = Lines::new(&g);
        // Zero level between columns 5 and 6 of the last axis.
        let values: Vec<f32> = (0..144).map(|p| if p % 12 <= 5 { 1.0 } else { -1.0 }).collect();
        let (mut near, mut tmp) = (vec![0u8; 144], vec![0u8; 144]);
        near_zero_level(&lines, &values, &mut near, &mut tmp);
        for p in 0..144 {
            let col = p % 12;
            assert_eq!(near[p] != 0, (3..=8).contains(&col), "point {p}");
        }
    }

    #[test]
    fn near_band_matches_brute_force_in_3d_with_a_periodic_axis() {
        let g = Grid::new(
            vec![
                Axis { lo: 0.0, hi: 1.0, points: 17, periodic: false },
                Axis { lo: 0.0, hi: 1.0, points: 9, periodic: true },
                Axis { lo: 0.0, hi: 1.0, points: 15, periodic: false },
            ],
            10_000,
        )
        .unwrap();
        let lines = Lines::new(&g);
        let values = g.sample(|x| (x[0] - 0.6 - 0.2 * (2.0 * std::f64::consts::PI * x[1]).sin()) * (x[2] - 0.2));
        let (mut near, mut tmp) = (vec![0u8; g.len()], vec![0u8; g.len()]);
        near_zero_level(&lines, &values, &mut near, &mut tmp);
        let shape = [17isize, 9, 15];
        let flat = |i: [isize; 3]| ((i[0] * 9 + i[1]) * 15 + i[2]) as usize;
        let norm = |i: [isize; 3]| -> Option<[isize; 3]> {
            let j = [i[0], i[1].rem_euclid(9), i[2]];
            ((0..17).contains(&j[0]) && (0..15).contains(&j[2])).then_some(j)
        };
        let is_edge = |i: [isize; 3]| {
            let s = values[flat(i)] >= 0.0;
            (0..3).any(|k| {
                [-1, 1].iter().any(|&o| {
                    let mut n = i;
                    n[k] += o;
                    norm(n).is_some_and(|n| (values[flat(n)] >= 0.0) != s)
                })
            })
        };
        let mut count = 0;
        for a in 0..shape[0] {
            for b in 0..shape[1] {
                for c in 0..shape[2] {
                    let mut expect = false;
                    for da in -2..=2 {
                        for db in -2..=2 {
                            for dc in -2..=2 {
                                if let Some(n) = norm([a + da, b + db, c + dc]) {
                                    expect |= is_edge(n);
                                }
                            }
                        }
                    }
                    count += usize::from(expect);
                    assert_eq!(near[flat([a, b, c])] != 0, expect, "({a}, {b}, {c})");
                }
            }
        }
        assert!(count > 0 && count < g.len(), "the test needs a zero level: {count}");
    }

    #[test]
    fn check_counts_sign_changes_and_ignores_the_far_field() {
        let g = Grid::new(vec![Axis { lo: 0.0, hi: 1.0, points: 20, periodic: true }], 1000).unwrap();
        let lines = Lines::new(&g);
        let before: Vec<f32> = (0..20).map(|i| if (5..10).contains(&i) { 1.0 } else { -1.0 }).collect();
        let mut m = Monitor::new(&before);
        let mut after = before.clone();
        after[15] = -50.0; // far from the zero level
        after[10] = 0.5; // a sign change next to it
        after[4] = -1.25; // near it
        let c = m.check(&lines, &after).unwrap();
        assert_eq!(c.sign_changes, 1);
        assert_eq!(c.residual, 1.5);
        after[3] = f32::NAN;
        assert_eq!(m.check(&lines, &after), Err(3));
    }
}
