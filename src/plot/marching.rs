//! Zero levels and superlevel sets of a 2-D field on a lattice, by marching squares.
//!
//! Owns: where the piecewise-linear interpolant of a field sampled at lattice nodes crosses zero
//! (a crossing on every cell edge whose ends differ in sign, placed linearly), the zero level as
//! segments and as polylines joined across cells, and the region `>= 0` as polygons that meet the
//! zero level exactly. It must not draw: `slice` turns these into SVG.

use std::collections::HashMap;

/// The field's value at node `(i, j)` of a lattice `nx` wide.
fn at(v: &[f32], nx: usize, i: usize, j: usize) -> f32 {
    v[j * nx + i]
}

/// The point where the field crosses zero between two nodes `(x, y, value)` of different sign.
fn cross(a: (f64, f64, f32), b: (f64, f64, f32)) -> (f64, f64) {
    let t = (a.2 / (a.2 - b.2)) as f64;
    (a.0 + t * (b.0 - a.0), a.1 + t * (b.1 - a.1))
}

/// The four corners of cell `(i, j)`, counter-clockwise from the lower left.
fn corners(xs: &[f64], ys: &[f64], v: &[f32], i: usize, j: usize) -> [(f64, f64, f32); 4] {
    let nx = xs.len();
    [
        (xs[i], ys[j], at(v, nx, i, j)),
        (xs[i + 1], ys[j], at(v, nx, i + 1, j)),
        (xs[i + 1], ys[j + 1], at(v, nx, i + 1, j + 1)),
        (xs[i], ys[j + 1], at(v, nx, i, j + 1)),
    ]
}

/// The lattice edges of cell `(i, j)` in the order of `corners` (bottom, right, top, left), each
/// named once for the whole lattice: `2 * node` for the edge along x from a node, `2 * node + 1`
/// along y.
fn edge_ids(nx: usize, i: usize, j: usize) -> [usize; 4] {
    let node = |i: usize, j: usize| j * nx + i;
    [2 * node(i, j), 2 * node(i + 1, j) + 1, 2 * node(i, j + 1), 2 * node(i, j) + 1]
}

/// The zero-level pieces inside each cell, as pairs of (edge id, crossing point). A cell whose
/// corners alternate in sign (a saddle) joins its inside corners through the middle, as
/// `superlevel_polygons` does.
fn cell_pieces(xs: &[f64], ys: &[f64], v: &[f32]) -> Vec<[(usize, (f64, f64)); 2]> {
    let nx = xs.len();
    let mut out = Vec::new();
    for j in 0..ys.len().saturating_sub(1) {
        for i in 0..nx.saturating_sub(1) {
            let c = corners(xs, ys, v, i, j);
            let ids = edge_ids(nx, i, j);
            let mut pts: Vec<(usize, (f64, f64))> = Vec::with_capacity(4);
            for k in 0..4 {
                let (a, b) = (c[k], c[(k + 1) % 4]);
                if (a.2 >= 0.0) != (b.2 >= 0.0) {
                    // The crossing is computed from the edge's ends in lattice order, so the two
                    // cells that share an edge place it at exactly the same point.
                    let (lo, hi) = if k < 2 { (a, b) } else { (b, a) };
                    pts.push((ids[k], cross(lo, hi)));
                }
            }
            if pts.len() == 2 {
                out.push([pts[0], pts[1]]);
            } else if pts.len() == 4 {
                out.push([pts[0], pts[1]]);
                out.push([pts[2], pts[3]]);
            }
        }
    }
    out
}

/// Zero-level segments of a 2-D field on a lattice (`v[j * nx + i]`, linear on cell edges).
pub fn contour(xs: &[f64], ys: &[f64], v: &[f32]) -> Vec<[(f64, f64); 2]> {
    cell_pieces(xs, ys, v).into_iter().map(|[a, b]| [a.1, b.1]).collect()
}

/// The zero level as polylines: the segments of `contour` joined where they share a cell edge. A
/// closed curve ends where it starts.
pub fn contour_lines(xs: &[f64], ys: &[f64], v: &[f32]) -> Vec<Vec<(f64, f64)>> {
    let pieces = cell_pieces(xs, ys, v);
    // Every edge crossing belongs to at most two pieces (the two cells sharing the edge).
    let mut by_edge: HashMap<usize, Vec<usize>> = HashMap::with_capacity(pieces.len() * 2);
    for (k, p) in pieces.iter().enumerate() {
        for end in p {
            by_edge.entry(end.0).or_default().push(k);
        }
    }
    let mut used = vec![false; pieces.len()];
    let mut lines = Vec::new();
    // The piece across `edge` from piece `k`, with the end it leaves by.
    let next = |k: usize, edge: usize, used: &[bool]| -> Option<(usize, usize, (f64, f64))> {
        let other = *by_edge.get(&edge)?.iter().find(|&&o| o != k && !used[o])?;
        let p = &pieces[other];
        let far = if p[0].0 == edge { p[1] } else { p[0] };
        Some((other, far.0, far.1))
    };
    for start in 0..pieces.len() {
        if used[start] {
            continue;
        }
        used[start] = true;
        let [a, b] = pieces[start];
        // Walk forward from b, then backward from a.
        let mut forward = vec![a.1, b.1];
        let (mut k, mut edge) = (start, b.0);
        while let Some((o, e, p)) = next(k, edge, &used) {
            used[o] = true;
            forward.push(p);
            (k, edge) = (o, e);
        }
        let mut backward = Vec::new();
        let (mut k, mut edge) = (start, a.0);
        while let Some((o, e, p)) = next(k, edge, &used) {
            used[o] = true;
            backward.push(p);
            (k, edge) = (o, e);
        }
        backward.reverse();
        backward.extend(forward);
        lines.push(backward);
    }
    lines
}

/// The region where the piecewise-linear interpolant of a slice is `>= 0`, as polygons: runs of
/// cells inside along x joined into one rectangle, cells the zero level crosses clipped along
/// it (the same crossings `contour` draws, so a fill meets the contour exactly).
pub fn superlevel_polygons(xs: &[f64], ys: &[f64], v: &[f32]) -> Vec<Vec<(f64, f64)>> {
    let nx = xs.len();
    let mut out = Vec::new();
    for j in 0..ys.len().saturating_sub(1) {
        let mut run: Option<usize> = None;
        for i in 0..nx.saturating_sub(1) {
            let c = corners(xs, ys, v, i, j);
            let inside = c.iter().filter(|p| p.2 >= 0.0).count();
            if inside == 4 {
                run.get_or_insert(i);
                continue;
            }
            if let Some(start) = run.take() {
                out.push(vec![(xs[start], ys[j]), (xs[i], ys[j]), (xs[i], ys[j + 1]), (xs[start], ys[j + 1])]);
            }
            if inside == 0 {
                continue;
            }
            let mut poly = Vec::with_capacity(6);
            for k in 0..4 {
                let (a, b) = (c[k], c[(k + 1) % 4]);
                if a.2 >= 0.0 {
                    poly.push((a.0, a.1));
                }
                if (a.2 >= 0.0) != (b.2 >= 0.0) {
                    let (lo, hi) = if k < 2 { (a, b) } else { (b, a) };
                    poly.push(cross(lo, hi));
                }
            }
            out.push(poly);
        }
        if let Some(start) = run {
            let last = nx - 1;
            out.push(vec![(xs[start], ys[j]), (xs[last], ys[j]), (xs[last], ys[j + 1]), (xs[start], ys[j + 1])]);
        }
    }
    out
}

/// The bilinear interpolant of the field at `(x, y)`; `None` outside the lattice. Inside a cell
/// it agrees with the crossings `contour` places on the cell's edges.
pub fn interpolate(xs: &[f64], ys: &[f64], v: &[f32], x: f64, y: f64) -> Option<f64> {
    let cell = |c: &[f64], t: f64| -> Option<(usize, f64)> {
        let (lo, hi) = (*c.first()?, *c.last()?);
        if c.len() < 2 || !(lo..=hi).contains(&t) {
            return None;
        }
        let step = (hi - lo) / (c.len() - 1) as f64;
        let i = (((t - lo) / step).floor() as usize).min(c.len() - 2);
        Some((i, ((t - c[i]) / (c[i + 1] - c[i])).clamp(0.0, 1.0)))
    };
    let ((i, s), (j, t)) = (cell(xs, x)?, cell(ys, y)?);
    let nx = xs.len();
    let f = |i: usize, j: usize| at(v, nx, i, j) as f64;
    let bottom = f(i, j) * (1.0 - s) + f(i + 1, j) * s;
    let top = f(i, j + 1) * (1.0 - s) + f(i + 1, j + 1) * s;
    Some(bottom * (1.0 - t) + top * t)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn contour_of_a_disc_lies_on_the_circle() {
        let xs: Vec<f64> = (0..41).map(|i| -2.0 + i as f64 * 0.1).collect();
        let v: Vec<f32> = xs.iter().flat_map(|&y| xs.iter().map(move |&x| (1.0 - x * x - y * y) as f32)).collect();
        let segs = contour(&xs, &xs, &v);
        assert!(segs.len() > 40);
        for s in &segs {
            for p in s {
                let r = (p.0 * p.0 + p.1 * p.1).sqrt();
                assert!((r - 1.0).abs() < 0.01, "{r}");
            }
        }
        // Joined, the segments are one closed curve through every segment.
        let lines = contour_lines(&xs, &xs, &v);
        assert_eq!(lines.len(), 1, "one circle, one polyline");
        let line = &lines[0];
        assert_eq!(line.len(), segs.len() + 1, "every segment once, and back to the start");
        assert_eq!(line.first(), line.last(), "the circle closes");
    }

    /// Two discs and a line that leaves the lattice: three polylines, the open one ending on the
    /// lattice's edge, and no point lost or repeated.
    #[test]
    fn contour_lines_join_each_curve_once() {
        let xs: Vec<f64> = (0..61).map(|i| i as f64 * 0.1).collect();
        let ys: Vec<f64> = (0..31).map(|j| j as f64 * 0.1).collect();
        let field = |x: f64, y: f64| {
            let d1 = 0.5 - (x - 1.0).hypot(y - 1.5);
            let d2 = 0.6 - (x - 3.0).hypot(y - 1.5);
            let right_of_line = x - 5.0 + 0.1 * y;
            d1.max(d2).max(right_of_line)
        };
        let v: Vec<f32> = ys.iter().flat_map(|&y| xs.iter().map(move |&x| field(x, y) as f32)).collect();
        let lines = contour_lines(&xs, &ys, &v);
        assert_eq!(lines.len(), 3, "{:?}", lines.iter().map(Vec::len).collect::<Vec<_>>());
        let closed = lines.iter().filter(|l| l.first() == l.last()).count();
        assert_eq!(closed, 2, "the two circles close, the line does not");
        let points: usize = lines.iter().map(|l| l.len() - 1).sum();
        assert_eq!(points, contour(&xs, &ys, &v).len(), "each segment is in exactly one polyline");
        let open = lines.iter().find(|l| l.first() != l.last()).unwrap();
        for end in [open[0], open[open.len() - 1]] {
            assert!(end.1.abs() < 1e-9 || (end.1 - 3.0).abs() < 1e-9, "an open line ends on the edge: {end:?}");
        }
    }

    /// The signed distance to a circle on a coarse, anisotropic lattice: every contour point lies
    /// within one cell of the true circle, and the contour goes all the way round.
    #[test]
    fn contour_of_a_signed_distance_lies_within_a_cell_of_the_circle() {
        let (cx, cy, r) = (0.3, -0.2, 1.3);
        let xs: Vec<f64> = (0..23).map(|i| -2.0 + i as f64 * (4.0 / 22.0)).collect();
        let ys: Vec<f64> = (0..17).map(|j| -2.0 + j as f64 * 0.25).collect();
        let v: Vec<f32> = ys
            .iter()
            .flat_map(|&y| xs.iter().map(move |&x| (r - ((x - cx).powi(2) + (y - cy).powi(2)).sqrt()) as f32))
            .collect();
        let segs = contour(&xs, &ys, &v);
        let cell = (xs[1] - xs[0]).hypot(ys[1] - ys[0]);
        let mut angles = Vec::new();
        for s in &segs {
            for p in s {
                let d = ((p.0 - cx).hypot(p.1 - cy) - r).abs();
                assert!(d <= cell, "a contour point lies {d} from the circle, more than a cell ({cell})");
                angles.push((p.1 - cy).atan2(p.0 - cx));
            }
        }
        angles.sort_by(f64::total_cmp);
        let widest_gap = angles
            .windows(2)
            .map(|w| w[1] - w[0])
            .chain(std::iter::once(angles[0] + 2.0 * std::f64::consts::PI - angles[angles.len() - 1]))
            .fold(0.0, f64::max);
        assert!(widest_gap < 0.3, "the contour leaves a gap of {widest_gap} rad");
        // The fill is the interpolant's superlevel set: its area is the disc's, to within the
        // cells the circle crosses, and it covers every node inside.
        let polys = superlevel_polygons(&xs, &ys, &v);
        let area: f64 = polys
            .iter()
            .map(|p| {
                let n = p.len();
                0.5 * (0..n).map(|k| p[k].0 * p[(k + 1) % n].1 - p[(k + 1) % n].0 * p[k].1).sum::<f64>()
            })
            .sum();
        let disc = std::f64::consts::PI * r * r;
        assert!((area - disc).abs() < 0.03 * disc, "filled area {area}, the disc's {disc}");
        let covers = |x: f64, y: f64| {
            polys.iter().any(|p| {
                let (lo_x, hi_x) =
                    p.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |a, q| (a.0.min(q.0), a.1.max(q.0)));
                let (lo_y, hi_y) =
                    p.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |a, q| (a.0.min(q.1), a.1.max(q.1)));
                lo_x <= x && x <= hi_x && lo_y <= y && y <= hi_y
            })
        };
        for &y in &ys {
            for &x in &xs {
                if (x - cx).hypot(y - cy) <= r {
                    assert!(covers(x, y), "node ({x}, {y}) inside the disc is not filled");
                }
            }
        }
    }

    #[test]
    fn the_interpolant_is_exact_on_bilinear_fields_and_none_outside() {
        let xs: Vec<f64> = (0..5).map(|i| i as f64 * 0.5).collect();
        let ys: Vec<f64> = (0..4).map(|j| 1.0 + j as f64).collect();
        let f = |x: f64, y: f64| 2.0 * x - y + 0.5 * x * y;
        let v: Vec<f32> = ys.iter().flat_map(|&y| xs.iter().map(move |&x| f(x, y) as f32)).collect();
        for (x, y) in [(0.0, 1.0), (0.3, 1.7), (1.99, 3.2), (2.0, 4.0)] {
            let got = interpolate(&xs, &ys, &v, x, y).unwrap();
            assert!((got - f(x, y)).abs() < 1e-5, "({x}, {y}): {got} against {}", f(x, y));
        }
        assert_eq!(interpolate(&xs, &ys, &v, -0.1, 2.0), None);
        assert_eq!(interpolate(&xs, &ys, &v, 1.0, 4.5), None);
    }
}
