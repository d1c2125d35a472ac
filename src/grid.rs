//! The lattice every value function lives on.
//!
//! Owns: the geometry of an n-dimensional lattice (1 to 6 axes, some periodic), the mapping between
//! flat C-order indices, multi-indices and coordinates, and `ValueGrid`, a dense `f32` array on a
//! lattice with `.npy` input and output. It must not know about modes, expressions or solvers.

use std::path::Path;

use ndarray::{ArrayD, IxDyn};
use rayon::prelude::*;
use thiserror::Error;

/// The largest number of axes a lattice may have.
pub const MAX_AXES: usize = 6;

/// One axis of the lattice: `points` nodes on `[lo, hi]`, endpoints included, or on `[lo, hi)` when
/// periodic (then `hi` is identified with `lo`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Axis {
    pub lo: f64,
    pub hi: f64,
    pub points: usize,
    pub periodic: bool,
}

impl Axis {
    /// Distance between neighbouring nodes.
    pub fn spacing(&self) -> f64 {
        if self.periodic {
            (self.hi - self.lo) / self.points as f64
        } else {
            (self.hi - self.lo) / (self.points - 1) as f64
        }
    }

    /// Coordinate of node `i`.
    pub fn coord(&self, i: usize) -> f64 {
        self.lo + i as f64 * self.spacing()
    }
}

/// Why a lattice could not be built.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum GridError {
    #[error("a grid needs 1 to {MAX_AXES} axes, got {0}")]
    AxisCount(usize),
    #[error("axis {axis} needs at least 3 points, got {points}")]
    TooFewPoints { axis: usize, points: usize },
    #[error("axis {axis} needs lo < hi, got lo = {lo}, hi = {hi}")]
    EmptyRange { axis: usize, lo: f64, hi: f64 },
    #[error("the grid has {points} points, more than the limit of {limit}")]
    TooManyPoints { points: u128, limit: u64 },
}

/// An n-dimensional lattice in C order (the last axis varies fastest).
#[derive(Debug, Clone, PartialEq)]
pub struct Grid {
    axes: Vec<Axis>,
    shape: Vec<usize>,
    strides: Vec<usize>,
    len: usize,
}

impl Grid {
    /// Builds a lattice, refusing one with more than `max_points` nodes before allocating anything.
    pub fn new(axes: Vec<Axis>, max_points: u64) -> Result<Grid, GridError> {
        if axes.is_empty() || axes.len() > MAX_AXES {
            return Err(GridError::AxisCount(axes.len()));
        }
        let mut total: u128 = 1;
        for (i, a) in axes.iter().enumerate() {
            if a.points < 3 {
                return Err(GridError::TooFewPoints { axis: i, points: a.points });
            }
            if !a.lo.is_finite() || !a.hi.is_finite() || a.lo >= a.hi {
                return Err(GridError::EmptyRange { axis: i, lo: a.lo, hi: a.hi });
            }
            total = total.saturating_mul(a.points as u128);
        }
        if total > max_points as u128 {
            return Err(GridError::TooManyPoints { points: total, limit: max_points });
        }
        let shape: Vec<usize> = axes.iter().map(|a| a.points).collect();
        let mut strides = vec![1usize; shape.len()];
        for i in (0..shape.len().saturating_sub(1)).rev() {
            strides[i] = strides[i + 1] * shape[i + 1];
        }
        Ok(Grid { axes, shape, strides, len: total as usize })
    }

    pub fn ndim(&self) -> usize {
        self.axes.len()
    }
    pub fn axes(&self) -> &[Axis] {
        &self.axes
    }
    pub fn axis(&self, i: usize) -> &Axis {
        &self.axes[i]
    }
    pub fn shape(&self) -> &[usize] {
        &self.shape
    }
    /// C-order strides in elements.
    pub fn strides(&self) -> &[usize] {
        &self.strides
    }
    /// Number of nodes.
    pub fn len(&self) -> usize {
        self.len
    }
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
    pub fn spacings(&self) -> Vec<f64> {
        self.axes.iter().map(Axis::spacing).collect()
    }
    /// Bytes of one `f32` value grid on this lattice.
    pub fn bytes_per_grid(&self) -> usize {
        self.len * std::mem::size_of::<f32>()
    }

    /// Multi-index of flat index `flat`, written into `out` (length `ndim`).
    pub fn unravel(&self, mut flat: usize, out: &mut [usize]) {
        for (k, &s) in self.strides.iter().enumerate() {
            out[k] = flat / s;
            flat %= s;
        }
    }

    /// Flat index of a multi-index.
    pub fn ravel(&self, idx: &[usize]) -> usize {
        idx.iter().zip(&self.strides).map(|(i, s)| i * s).sum()
    }

    /// Coordinates of node `flat`, written into `out` (length `ndim`).
    pub fn point(&self, flat: usize, out: &mut [f64]) {
        let mut rest = flat;
        for (k, &s) in self.strides.iter().enumerate() {
            let i = rest / s;
            rest %= s;
            out[k] = self.axes[k].coord(i);
        }
    }

    /// Whether a state lies in the lattice's box (periodic axes contain every value).
    pub fn contains(&self, x: &[f64]) -> bool {
        x.len() == self.ndim()
            && self.axes.iter().zip(x).all(|(a, &v)| v.is_finite() && (a.periodic || (v >= a.lo && v <= a.hi)))
    }

    /// Wraps the periodic components of `x` into their axis' range `[lo, hi)`; the others stay.
    pub fn wrap(&self, x: &mut [f64]) {
        for (a, v) in self.axes.iter().zip(x.iter_mut()) {
            if a.periodic && v.is_finite() {
                *v = a.lo + (*v - a.lo).rem_euclid(a.hi - a.lo);
                if *v >= a.hi {
                    *v = a.lo;
                }
            }
        }
    }

    /// The multilinear interpolation of `values` (one per node) at `x`, as the filter's grid CBFs
    /// interpolate (periodic axes wrap); `None` when `x` lies outside the box, is not finite, or has
    /// the wrong length.
    pub fn interpolate(&self, values: &[f32], x: &[f64]) -> Option<f64> {
        let n = self.ndim();
        if values.len() != self.len || !self.contains(x) {
            return None;
        }
        let mut origin = 0usize;
        let mut frac = [0f64; MAX_AXES];
        let mut step = [0usize; MAX_AXES];
        for (i, (a, &v)) in self.axes.iter().zip(x).enumerate() {
            let s = self.strides[i];
            let t = if a.periodic { (v - a.lo).rem_euclid(a.hi - a.lo) } else { v - a.lo } / a.spacing();
            let last = if a.periodic { a.points - 1 } else { a.points - 2 };
            let k = (t.floor().max(0.0) as usize).min(last);
            frac[i] = (t - k as f64).clamp(0.0, 1.0);
            origin += k * s;
            // The upper neighbour, wrapping to node 0 on a periodic axis.
            step[i] = if a.periodic && k + 1 == a.points { 0usize.wrapping_sub(k * s) } else { s };
        }
        let mut value = 0f64;
        for corner in 0..(1usize << n) {
            let mut w = 1f64;
            let mut node = origin;
            for i in 0..n {
                if corner & (1 << i) != 0 {
                    w *= frac[i];
                    node = node.wrapping_add(step[i]);
                } else {
                    w *= 1.0 - frac[i];
                }
            }
            if w != 0.0 {
                value += w * values[node] as f64;
            }
        }
        Some(value)
    }

    /// Evaluates `f` at every node, in parallel, into a new value array. `f` receives the node's
    /// coordinates; its result is stored as `f32`.
    pub fn sample<F>(&self, f: F) -> Vec<f32>
    where
        F: Fn(&[f64]) -> f64 + Sync,
    {
        let n = self.ndim();
        let mut out = vec![0f32; self.len];
        let chunk = 4096;
        out.par_chunks_mut(chunk).enumerate().for_each(|(c, slice)| {
            let mut x = [0f64; MAX_AXES];
            for (j, v) in slice.iter_mut().enumerate() {
                self.point(c * chunk + j, &mut x[..n]);
                *v = f(&x[..n]) as f32;
            }
        });
        out
    }
}

/// Why a `.npy` file could not be read or written.
#[derive(Debug, Error)]
pub enum NpyError {
    #[error("cannot read or write {path}: {source}")]
    Io { path: String, source: std::io::Error },
    #[error("{path} is not a float32 C-order .npy file: {message}")]
    Format { path: String, message: String },
    #[error("{path} has shape {found:?}, expected {expected:?}")]
    Shape { path: String, found: Vec<usize>, expected: Vec<usize> },
}

/// A dense `f32` value array on a lattice, C order, axes in the spec's `states` order.
#[derive(Debug, Clone, PartialEq)]
pub struct ValueGrid {
    pub shape: Vec<usize>,
    pub values: Vec<f32>,
}

impl ValueGrid {
    pub fn new(shape: Vec<usize>, values: Vec<f32>) -> ValueGrid {
        assert_eq!(shape.iter().product::<usize>(), values.len(), "shape and values disagree");
        ValueGrid { shape, values }
    }

    /// Encodes the array as a NumPy `.npy` file (format 1.0, `<f4`, C order) in memory.
    pub fn to_npy_bytes(&self) -> Vec<u8> {
        let arr =
            ArrayD::from_shape_vec(IxDyn(&self.shape), self.values.clone()).expect("shape checked at construction");
        let mut buf = Vec::with_capacity(self.values.len() * 4 + 128);
        ndarray_npy::WriteNpyExt::write_npy(&arr, &mut buf).expect("writing to memory cannot fail");
        buf
    }

    /// Decodes a `.npy` file held in memory.
    pub fn from_npy_bytes(bytes: &[u8], what: &str) -> Result<ValueGrid, NpyError> {
        let arr: ArrayD<f32> = ndarray_npy::ReadNpyExt::read_npy(std::io::Cursor::new(bytes))
            .map_err(|e| NpyError::Format { path: what.to_string(), message: e.to_string() })?;
        let shape = arr.shape().to_vec();
        let values =
            if arr.is_standard_layout() { arr.into_raw_vec_and_offset().0 } else { arr.iter().copied().collect() };
        Ok(ValueGrid { shape, values })
    }

    pub fn write_npy(&self, path: &Path) -> Result<(), NpyError> {
        std::fs::write(path, self.to_npy_bytes())
            .map_err(|source| NpyError::Io { path: path.display().to_string(), source })
    }

    pub fn read_npy(path: &Path) -> Result<ValueGrid, NpyError> {
        let bytes = std::fs::read(path).map_err(|source| NpyError::Io { path: path.display().to_string(), source })?;
        ValueGrid::from_npy_bytes(&bytes, &path.display().to_string())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid3() -> Grid {
        Grid::new(
            vec![
                Axis { lo: -20.0, hi: 120.0, points: 36, periodic: false },
                Axis { lo: 10.0, hi: 40.0, points: 51, periodic: false },
                Axis { lo: -std::f64::consts::PI, hi: std::f64::consts::PI, points: 8, periodic: true },
            ],
            1 << 30,
        )
        .unwrap()
    }

    #[test]
    fn ravel_and_unravel_are_inverse() {
        let g = grid3();
        let mut idx = [0usize; 3];
        for flat in [0, 1, 7, 8, 407, g.len() - 1] {
            g.unravel(flat, &mut idx);
            assert_eq!(g.ravel(&idx), flat);
        }
        assert_eq!(g.strides(), &[51 * 8, 8, 1]);
    }

    #[test]
    fn periodic_axis_excludes_hi() {
        let g = grid3();
        let a = g.axis(2);
        assert!((a.spacing() - std::f64::consts::PI / 4.0).abs() < 1e-12);
        assert!((a.coord(7) - (std::f64::consts::PI - a.spacing())).abs() < 1e-12);
        assert!((g.axis(0).coord(35) - 120.0).abs() < 1e-9);
    }

    #[test]
    fn refuses_bad_geometry_before_allocating() {
        let big = Axis { lo: 0.0, hi: 1.0, points: 100_000, periodic: false };
        assert!(matches!(
            Grid::new(vec![big; 3], 1 << 30),
            Err(GridError::TooManyPoints { points: 1_000_000_000_000_000, .. })
        ));
        let two = Axis { lo: 0.0, hi: 1.0, points: 2, periodic: false };
        assert_eq!(Grid::new(vec![two], 100), Err(GridError::TooFewPoints { axis: 0, points: 2 }));
        let inv = Axis { lo: 1.0, hi: 1.0, points: 3, periodic: false };
        assert!(matches!(Grid::new(vec![inv], 100), Err(GridError::EmptyRange { axis: 0, .. })));
        assert_eq!(Grid::new(vec![], 100), Err(GridError::AxisCount(0)));
    }

    #[test]
    fn sampling_visits_every_node_in_c_order() {
        let g = grid3();
        let v = g.sample(|x| x[0] * 1000.0 + x[1] * 10.0 + x[2]);
        let mut x = [0.0; 3];
        for flat in [0, 5, 1000, g.len() - 1] {
            g.point(flat, &mut x);
            assert_eq!(v[flat], (x[0] * 1000.0 + x[1] * 10.0 + x[2]) as f32);
        }
    }

    #[test]
    fn interpolation_is_exact_on_multilinear_functions_and_wraps_periodic_axes() {
        let g = grid3();
        // Affine in the two open axes: reproduced exactly between nodes.
        let v = g.sample(|x| 0.5 * x[0] - 2.0 * x[1] + 3.0);
        for x in [[0.3, 11.1, 0.2], [-20.0, 10.0, 0.0], [120.0, 40.0, 1.0], [57.7, 23.45, -3.0]] {
            let want = 0.5 * x[0] - 2.0 * x[1] + 3.0;
            let got = g.interpolate(&v, &x).unwrap();
            assert!((got - want).abs() < 1e-3 * want.abs().max(1.0), "{x:?}: {got} vs {want}");
        }
        // At a node, the node's value; across the periodic seam, between the last node and node 0.
        let w = g.sample(|x| x[2]);
        let mut x = [0.0; 3];
        g.point(3, &mut x);
        assert_eq!(g.interpolate(&w, &x).unwrap(), w[3] as f64);
        let a = g.axis(2);
        let seam = a.coord(7) + 0.5 * a.spacing();
        let mid = (w[7] as f64 + w[0] as f64) / 2.0;
        assert!((g.interpolate(&w, &[0.0, 20.0, seam]).unwrap() - mid).abs() < 1e-6);
        assert!((g.interpolate(&w, &[0.0, 20.0, seam + 2.0 * std::f64::consts::PI]).unwrap() - mid).abs() < 1e-6);
        assert_eq!(g.interpolate(&v, &[121.0, 20.0, 0.0]), None);
        assert_eq!(g.interpolate(&v, &[0.0, f64::NAN, 0.0]), None);
        assert_eq!(g.interpolate(&v, &[0.0, 20.0]), None);
        assert_eq!(g.interpolate(&v[1..], &[0.0, 20.0, 0.0]), None);
    }

    #[test]
    fn wrapping_brings_periodic_components_into_their_range_and_leaves_the_others() {
        let g = grid3();
        let pi = std::f64::consts::PI;
        let mut x = [5.0, 20.0, pi + 0.5];
        g.wrap(&mut x);
        assert_eq!(x[..2], [5.0, 20.0]);
        assert!((x[2] - (-pi + 0.5)).abs() < 1e-12, "{x:?}");
        let mut at_hi = [0.0, 10.0, pi];
        g.wrap(&mut at_hi);
        assert!((at_hi[2] + pi).abs() < 1e-12);
        let mut far = [200.0, -5.0, -7.0 * pi + 0.25];
        g.wrap(&mut far);
        assert_eq!(far[..2], [200.0, -5.0]);
        assert!((far[2] - (-pi + 0.25)).abs() < 1e-9, "{far:?}");
    }

    #[test]
    fn npy_round_trip_is_exact() {
        let g = grid3();
        let vg = ValueGrid::new(g.shape().to_vec(), g.sample(|x| (x[0] * 0.37).sin() * x[1] - x[2]));
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("v.npy");
        vg.write_npy(&path).unwrap();
        let back = ValueGrid::read_npy(&path).unwrap();
        assert_eq!(back, vg);
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(&bytes[..6], b"\x93NUMPY");
        let header = String::from_utf8_lossy(&bytes[10..80]);
        assert!(header.contains("'descr': '<f4'"), "{header}");
        assert!(header.contains("'fortran_order': False"), "{header}");
        assert!(header.contains("(36, 51, 8)"), "{header}");
    }

    #[test]
    fn npy_refuses_other_dtypes() {
        let arr = ArrayD::<f64>::zeros(IxDyn(&[3, 3]));
        let mut buf = Vec::new();
        ndarray_npy::WriteNpyExt::write_npy(&arr, &mut buf).unwrap();
        assert!(matches!(ValueGrid::from_npy_bytes(&buf, "x.npy"), Err(NpyError::Format { .. })));
    }
}
