//! The solver's view of a lattice: lines along the last (contiguous) axis, and their ghost cells.
//!
//! Owns: splitting a C-order grid into lines of the last axis, finding the neighbour line at an
//! offset along any other axis, and the boundary conditions that supply values beyond an edge:
//! wrapping on periodic axes, and hj_reachability's `extrapolate_away_from_zero` on the others
//! (ghost `m` cells out = `edge + sign(edge) * |edge - inner| * m`). It must not know about
//! schemes, dynamics or time stepping.

use super::lanes::LANES;
use crate::grid::Grid;

/// Spare elements every array the stepper reads carries beyond the grid's points, so that lines
/// are processed in whole SIMD widths (`line_width`) without scalar tails; what is computed for
/// the spare lanes is never stored.
pub(crate) const TAIL: usize = 16;

/// Geometry of the lines of a grid.
#[derive(Debug, Clone)]
pub(crate) struct Lines {
    pub shape: Vec<usize>,
    pub strides: Vec<usize>,
    pub periodic: Vec<bool>,
    /// Points on one line (the length of the last axis).
    pub line_len: usize,
    /// Number of lines (the product of the other axes' lengths; 1 for a 1-D grid).
    pub n_lines: usize,
}

/// Where the values of a neighbour line come from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Neighbour {
    /// A line of the grid, by the flat index of its first point.
    Line(usize),
    /// A ghost line extrapolated from the edge line and the line next to it, `cells` beyond the edge.
    Ghost { edge: usize, inner: usize, cells: f32 },
}

impl Lines {
    pub fn new(grid: &Grid) -> Lines {
        let shape = grid.shape().to_vec();
        let line_len = *shape.last().unwrap_or(&1);
        Lines {
            n_lines: grid.len() / line_len.max(1),
            strides: grid.strides().to_vec(),
            periodic: grid.axes().iter().map(|a| a.periodic).collect(),
            shape,
            line_len,
        }
    }

    /// `line_len` rounded up to a whole number of SIMD lanes (at most `TAIL` more).
    pub fn line_width(&self) -> usize {
        self.line_len.next_multiple_of(LANES)
    }

    pub fn ndim(&self) -> usize {
        self.shape.len()
    }

    /// Multi-index of line `line` on the axes before the last, written into `idx[..ndim - 1]`.
    pub fn line_index(&self, line: usize, idx: &mut [usize]) {
        let mut rest = line * self.line_len;
        for (i, s) in idx.iter_mut().zip(&self.strides[..self.ndim() - 1]) {
            *i = rest / s;
            rest %= s;
        }
    }

    /// Moves the multi-index `idx[..ndim - 1]` of a line to the next line.
    #[inline]
    pub fn advance(&self, idx: &mut [usize]) {
        for k in (0..self.ndim() - 1).rev() {
            idx[k] += 1;
            if idx[k] < self.shape[k] {
                return;
            }
            idx[k] = 0;
        }
    }

    /// The neighbour at offset `offset` along axis `axis` of the line starting at flat index
    /// `base`, whose index on that axis is `j`.
    pub fn neighbour(&self, axis: usize, j: usize, base: usize, offset: isize) -> Neighbour {
        let n = self.shape[axis] as isize;
        let s = self.strides[axis];
        let t = j as isize + offset;
        let first = base - j * s;
        if (0..n).contains(&t) {
            Neighbour::Line(first + t as usize * s)
        } else if self.periodic[axis] {
            Neighbour::Line(first + t.rem_euclid(n) as usize * s)
        } else if t < 0 {
            Neighbour::Ghost { edge: first, inner: first + s, cells: (-t) as f32 }
        } else {
            let edge = first + (n as usize - 1) * s;
            Neighbour::Ghost { edge, inner: edge - s, cells: (t - (n - 1)) as f32 }
        }
    }
}

/// hj_reachability's `extrapolate_away_from_zero`: continue linearly from the edge with the
/// magnitude of the edge slope, away from zero (a value of exactly zero is continued flat).
#[inline(always)]
pub(crate) fn away_from_zero(edge: f32, inner: f32, cells: f32) -> f32 {
    let sign = if edge > 0.0 {
        1.0
    } else if edge < 0.0 {
        -1.0
    } else {
        0.0
    };
    edge + sign * (edge - inner).abs() * cells
}

/// Fills a ghost line `out` from the edge line and its inner neighbour.
#[inline(always)]
pub(crate) fn fill_ghost(out: &mut [f32], edge: &[f32], inner: &[f32], cells: f32) {
    let n = out.len();
    let (edge, inner) = (&edge[..n], &inner[..n]);
    for i in 0..n {
        out[i] = away_from_zero(edge[i], inner[i], cells);
    }
}

/// Copies `line` into `padded[3..3 + len]` and writes `pad` ghost cells on each side (the other
/// slots are left as they are: narrower stencils and spare lanes never use them).
#[cfg(test)]
pub(crate) fn fill_padded(padded: &mut [f32], line: &[f32], pad: usize, periodic: bool) {
    padded[3..3 + line.len()].copy_from_slice(line);
    pad_line(padded, line.len(), pad, periodic);
}

/// Writes `pad` ghost cells on each side of the line of `len` values held in `padded[3..3 + len]`.
#[inline(always)]
pub(crate) fn pad_line(padded: &mut [f32], len: usize, pad: usize, periodic: bool) {
    let n = len;
    for o in 1..=pad {
        let (left, right) = if periodic {
            (padded[3 + (n - o % n) % n], padded[3 + (n - 1 + o) % n])
        } else {
            (
                away_from_zero(padded[3], padded[4], o as f32),
                away_from_zero(padded[3 + n - 1], padded[3 + n - 2], o as f32),
            )
        };
        padded[3 - o] = left;
        padded[3 + n - 1 + o] = right;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::Axis;

    #[test]
    fn extrapolation_matches_hj_away_from_zero() {
        // Positive edge: grows, whatever the slope's sign.
        assert_eq!(away_from_zero(2.0, 3.0, 2.0), 4.0);
        assert_eq!(away_from_zero(2.0, 1.0, 1.0), 3.0);
        // Negative edge: falls.
        assert_eq!(away_from_zero(-2.0, -1.0, 3.0), -5.0);
        // Zero edge: flat.
        assert_eq!(away_from_zero(0.0, 1.0, 3.0), 0.0);
    }

    #[test]
    fn padded_line_has_ghosts_on_both_sides() {
        let mut p = [9f32; 12];
        fill_padded(&mut p, &[1.0, 2.0, 4.0, -1.0, -3.0, -4.0], 3, false);
        assert_eq!(p, [4.0, 3.0, 2.0, 1.0, 2.0, 4.0, -1.0, -3.0, -4.0, -5.0, -6.0, -7.0]);
        let mut p = [9f32; 10];
        fill_padded(&mut p, &[1.0, 2.0, 3.0, 4.0], 3, true);
        assert_eq!(p, [2.0, 3.0, 4.0, 1.0, 2.0, 3.0, 4.0, 1.0, 2.0, 3.0]);
        // A periodic axis shorter than the stencil wraps more than once.
        let mut p = [9f32; 9];
        fill_padded(&mut p, &[1.0, 2.0, 3.0], 3, true);
        assert_eq!(p, [1.0, 2.0, 3.0, 1.0, 2.0, 3.0, 1.0, 2.0, 3.0]);
    }

    #[test]
    fn neighbours_wrap_or_extrapolate() {
        let g = Grid::new(
            vec![
                Axis { lo: 0.0, hi: 1.0, points: 4, periodic: false },
                Axis { lo: 0.0, hi: 1.0, points: 5, periodic: true },
                Axis { lo: 0.0, hi: 1.0, points: 3, periodic: false },
            ],
            1000,
        )
        .unwrap();
        let l = Lines::new(&g);
        assert_eq!((l.line_len, l.n_lines), (3, 20));
        let mut idx = [0usize; 2];
        l.line_index(7, &mut idx);
        assert_eq!(idx, [1, 2]);
        let mut next = idx;
        for line in 8..20 {
            l.advance(&mut next);
            l.line_index(line, &mut idx);
            assert_eq!(next, idx, "line {line}");
        }
        let base = 7 * 3;
        assert_eq!(l.neighbour(0, 1, base, 1), Neighbour::Line(base + 15));
        assert_eq!(l.neighbour(0, 1, base, -2), Neighbour::Ghost { edge: 6, inner: 21, cells: 1.0 });
        assert_eq!(l.neighbour(0, 1, base, 3), Neighbour::Ghost { edge: 51, inner: 36, cells: 1.0 });
        assert_eq!(l.neighbour(1, 2, base, 3), Neighbour::Line(15));
        assert_eq!(l.neighbour(1, 2, base, -3), Neighbour::Line(15 + 12));
    }
}
