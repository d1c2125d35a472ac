//! Pictures of level sets and trajectories, as SVG (plotters).
//!
//! Owns: 2-D slices of value grids (the zero level as a contour by marching squares, the
//! superlevel set shaded), trajectories drawn over them with their switch points, and time series.
//! It must not compute sets or run simulations: it draws what it is given.

use plotters::prelude::*;

use crate::grid::{Grid, MAX_AXES};

/// Colours of successive layers (Okabe-Ito, readable by colour-blind people).
const PALETTE: [RGBColor; 8] = [
    RGBColor(0, 114, 178),
    RGBColor(213, 94, 0),
    RGBColor(0, 158, 115),
    RGBColor(204, 121, 167),
    RGBColor(230, 159, 0),
    RGBColor(86, 180, 233),
    RGBColor(240, 228, 66),
    RGBColor(0, 0, 0),
];

pub fn colour(i: usize) -> RGBColor {
    PALETTE[i % PALETTE.len()]
}

/// One value grid to draw: its zero level as a contour, its superlevel set shaded.
pub struct Layer<'a> {
    pub label: String,
    pub values: &'a [f32],
}

/// A curve in the plane of the plot, with marked points (switches).
pub struct Curve {
    pub label: String,
    pub points: Vec<(f64, f64)>,
    pub marks: Vec<(f64, f64)>,
}

/// Which plane to cut and where: axes `x` and `y`, the other axes at node `fixed[i]`.
#[derive(Debug, Clone)]
pub struct Slice {
    pub x: usize,
    pub y: usize,
    pub fixed: Vec<usize>,
}

impl Slice {
    /// The slice through axes `x`, `y` with the other axes at the nodes nearest `at` (the middle
    /// of their range where `at` is `None`).
    pub fn new(grid: &Grid, x: usize, y: usize, at: &[Option<f64>]) -> Slice {
        let fixed = (0..grid.ndim())
            .map(|i| {
                let a = grid.axis(i);
                match at.get(i).copied().flatten() {
                    Some(v) => {
                        let t = ((v - a.lo) / a.spacing()).round();
                        t.clamp(0.0, (a.points - 1) as f64) as usize
                    }
                    None => a.points / 2,
                }
            })
            .collect();
        Slice { x, y, fixed }
    }

    /// The values of `values` on the slice, indexed `[j * nx + i]` (i along x, j along y).
    pub fn extract(&self, grid: &Grid, values: &[f32]) -> Vec<f32> {
        let (nx, ny) = (grid.shape()[self.x], grid.shape()[self.y]);
        let mut idx = [0usize; MAX_AXES];
        idx[..grid.ndim()].copy_from_slice(&self.fixed);
        let mut out = vec![0f32; nx * ny];
        for j in 0..ny {
            for i in 0..nx {
                idx[self.x] = i;
                idx[self.y] = j;
                out[j * nx + i] = values[grid.ravel(&idx[..grid.ndim()])];
            }
        }
        out
    }

    /// A human description of the fixed axes, e.g. `p = 96, v = 25`.
    pub fn describe(&self, grid: &Grid, names: &[String]) -> String {
        (0..grid.ndim())
            .filter(|&i| i != self.x && i != self.y)
            .map(|i| format!("{} = {:.3}", names[i], grid.axis(i).coord(self.fixed[i])))
            .collect::<Vec<_>>()
            .join(", ")
    }
}

/// Zero-level segments of a 2-D field on a lattice (marching squares, linear on cell edges).
pub fn contour(xs: &[f64], ys: &[f64], v: &[f32]) -> Vec<[(f64, f64); 2]> {
    let nx = xs.len();
    let mut segs = Vec::new();
    let cross = |a: (f64, f64, f32), b: (f64, f64, f32)| -> (f64, f64) {
        let t = (a.2 / (a.2 - b.2)) as f64;
        (a.0 + t * (b.0 - a.0), a.1 + t * (b.1 - a.1))
    };
    for j in 0..ys.len().saturating_sub(1) {
        for i in 0..nx.saturating_sub(1) {
            let c = [
                (xs[i], ys[j], v[j * nx + i]),
                (xs[i + 1], ys[j], v[j * nx + i + 1]),
                (xs[i + 1], ys[j + 1], v[(j + 1) * nx + i + 1]),
                (xs[i], ys[j + 1], v[(j + 1) * nx + i]),
            ];
            let mut pts = Vec::with_capacity(4);
            for k in 0..4 {
                let (a, b) = (c[k], c[(k + 1) % 4]);
                if (a.2 >= 0.0) != (b.2 >= 0.0) {
                    pts.push(cross(a, b));
                }
            }
            if pts.len() == 2 {
                segs.push([pts[0], pts[1]]);
            } else if pts.len() == 4 {
                segs.push([pts[0], pts[1]]);
                segs.push([pts[2], pts[3]]);
            }
        }
    }
    segs
}

fn axis_label(names: &[String], units: &dyn Fn(&str) -> Option<String>, i: usize) -> String {
    match units(&names[i]) {
        Some(u) => format!("{} [{u}]", names[i]),
        None => names[i].clone(),
    }
}

/// A slice of several grids (contours and shading) with curves drawn over it.
#[allow(clippy::too_many_arguments)]
pub fn slice_svg(
    title: &str,
    grid: &Grid,
    names: &[String],
    units: &dyn Fn(&str) -> Option<String>,
    slice: &Slice,
    layers: &[Layer],
    curves: &[Curve],
    size: (u32, u32),
) -> Result<String, String> {
    let ax = grid.axis(slice.x);
    let ay = grid.axis(slice.y);
    let xs: Vec<f64> = (0..ax.points).map(|i| ax.coord(i)).collect();
    let ys: Vec<f64> = (0..ay.points).map(|j| ay.coord(j)).collect();
    let (x1, y1) = (*xs.last().unwrap_or(&ax.hi), *ys.last().unwrap_or(&ay.hi));
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, size).into_drawing_area();
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        let subtitle = slice.describe(grid, names);
        let caption = if subtitle.is_empty() { title.to_string() } else { format!("{title} ({subtitle})") };
        let mut chart = ChartBuilder::on(&root)
            .caption(caption, ("sans-serif", 16))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(55)
            .build_cartesian_2d(ax.lo..x1, ay.lo..y1)
            .map_err(|e| e.to_string())?;
        chart
            .configure_mesh()
            .x_desc(axis_label(names, units, slice.x))
            .y_desc(axis_label(names, units, slice.y))
            .light_line_style(WHITE.mix(0.0))
            .draw()
            .map_err(|e| e.to_string())?;
        let (hx, hy) = (ax.spacing() / 2.0, ay.spacing() / 2.0);
        for (k, layer) in layers.iter().enumerate() {
            let col = colour(k);
            let v = slice.extract(grid, layer.values);
            let cells =
                xs.iter().enumerate().flat_map(|(i, &x)| ys.iter().enumerate().map(move |(j, &y)| (i, j, x, y)));
            chart
                .draw_series(
                    cells.filter(|&(i, j, _, _)| v[j * xs.len() + i] >= 0.0).map(|(_, _, x, y)| {
                        Rectangle::new([(x - hx, y - hy), (x + hx, y + hy)], col.mix(0.12).filled())
                    }),
                )
                .map_err(|e| e.to_string())?;
            chart
                .draw_series(
                    contour(&xs, &ys, &v).into_iter().map(|s| PathElement::new(s.to_vec(), col.stroke_width(2))),
                )
                .map_err(|e| e.to_string())?
                .label(format!("{} >= 0", layer.label))
                .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 16, y + 5)], col.mix(0.5).filled()));
        }
        for (k, c) in curves.iter().enumerate() {
            let col = colour(layers.len() + k);
            chart
                .draw_series(LineSeries::new(c.points.clone(), col.stroke_width(2)))
                .map_err(|e| e.to_string())?
                .label(c.label.clone())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], col.stroke_width(2)));
            chart
                .draw_series(c.marks.iter().map(|&p| Cross::new(p, 6, col.stroke_width(2))))
                .map_err(|e| e.to_string())?;
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .position(SeriesLabelPosition::UpperRight)
            .draw()
            .map_err(|e| e.to_string())?;
        root.present().map_err(|e| e.to_string())?;
    }
    Ok(svg)
}

/// Time series: several labelled curves against time, with vertical marks (switch times).
pub fn time_series_svg(
    title: &str,
    y_label: &str,
    series: &[(String, Vec<(f64, f64)>)],
    marks: &[f64],
    zero_line: bool,
    size: (u32, u32),
) -> Result<String, String> {
    let (mut t0, mut t1, mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    for (_, pts) in series {
        for &(t, y) in pts {
            if t.is_finite() && y.is_finite() {
                t0 = t0.min(t);
                t1 = t1.max(t);
                y0 = y0.min(y);
                y1 = y1.max(y);
            }
        }
    }
    if !t0.is_finite() {
        (t0, t1, y0, y1) = (0.0, 1.0, 0.0, 1.0);
    }
    if zero_line {
        y0 = y0.min(0.0);
        y1 = y1.max(0.0);
    }
    let pad = ((y1 - y0) * 0.05).max(1e-9);
    let (y0, y1) = (y0 - pad, y1 + pad);
    let t1 = if t1 > t0 { t1 } else { t0 + 1.0 };
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, size).into_drawing_area();
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 16))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(t0..t1, y0..y1)
            .map_err(|e| e.to_string())?;
        chart
            .configure_mesh()
            .x_desc("t [s]")
            .y_desc(y_label)
            .light_line_style(WHITE.mix(0.0))
            .draw()
            .map_err(|e| e.to_string())?;
        if zero_line {
            chart
                .draw_series(LineSeries::new(vec![(t0, 0.0), (t1, 0.0)], BLACK.mix(0.6).stroke_width(1)))
                .map_err(|e| e.to_string())?;
        }
        for &m in marks {
            chart
                .draw_series(LineSeries::new(vec![(m, y0), (m, y1)], RGBColor(120, 120, 120).stroke_width(1)))
                .map_err(|e| e.to_string())?;
        }
        for (k, (label, pts)) in series.iter().enumerate() {
            let col = colour(k);
            chart
                .draw_series(LineSeries::new(pts.iter().copied().filter(|p| p.1.is_finite()), col.stroke_width(2)))
                .map_err(|e| e.to_string())?
                .label(label.clone())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], col.stroke_width(2)));
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .position(SeriesLabelPosition::LowerRight)
            .draw()
            .map_err(|e| e.to_string())?;
        root.present().map_err(|e| e.to_string())?;
    }
    Ok(svg)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::Axis;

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
    }

    #[test]
    fn slices_snap_to_nodes_and_render() {
        let g = Grid::new(vec![Axis { lo: 0.0, hi: 10.0, points: 11, periodic: false }; 3], 10_000).unwrap();
        let vals = g.sample(|x| 5.0 - x[0] + 0.1 * x[2]);
        let s = Slice::new(&g, 0, 1, &[None, None, Some(7.2)]);
        assert_eq!(s.fixed, vec![5, 5, 7]);
        let plane = s.extract(&g, &vals);
        assert_eq!(plane[3], (5.0 - 3.0 + 0.7) as f32);
        let names: Vec<String> = ["a", "b", "c"].iter().map(|s| s.to_string()).collect();
        let svg = slice_svg(
            "test",
            &g,
            &names,
            &|n| (n == "a").then(|| "m".to_string()),
            &s,
            &[Layer { label: "safe".into(), values: &vals }],
            &[Curve { label: "run".into(), points: vec![(1.0, 1.0), (2.0, 3.0)], marks: vec![(2.0, 3.0)] }],
            (640, 480),
        )
        .unwrap();
        assert!(svg.starts_with("<svg") && svg.contains("a [m]"), "{svg}");
        assert!(svg.contains("safe &gt;= 0") || svg.contains("safe >= 0"), "legend missing");
        assert!(svg.contains("c = 7.000"));
    }
}
