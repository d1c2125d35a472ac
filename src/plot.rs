//! Pictures of level sets and trajectories, as SVG (plotters).
//!
//! Owns: the drawing primitives of every figure: 2-D slices of value grids (the zero level as a
//! contour by marching squares, the superlevel set shaded), curves and marked points drawn over
//! them, time-series panels, titles and legends placed beside the data, never on it. It must not
//! compute sets, run simulations or know which grids a figure shows: `figures` composes.

use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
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

/// The colour of layer or series `i`.
pub fn colour(i: usize) -> RGBColor {
    PALETTE[i % PALETTE.len()]
}

/// The colour of marked switch points and switch times.
pub const SWITCH_COLOUR: RGBColor = RGBColor(200, 0, 40);
const GRID_LINE: RGBColor = RGBColor(225, 225, 225);
const FONT: &str = "sans-serif";
const TITLE_PX: u32 = 18;
const SUBTITLE_PX: u32 = 13;
const PANEL_TITLE_PX: u32 = 15;
const LEGEND_PX: u32 = 13;
const LEGEND_ROW: u32 = 19;

/// The drawing surface of every figure.
pub type Area<'a> = DrawingArea<SVGBackend<'a>, Shift>;

fn draw_err<E: std::fmt::Display>(e: E) -> String {
    e.to_string()
}

/// One value grid to draw: its zero level as a contour, its superlevel set shaded.
pub struct Layer<'a> {
    pub label: String,
    pub values: &'a [f32],
}

/// How a curve's marked points are drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Marker {
    Cross,
    Circle,
}

/// A curve in the plane of the plot, with marked points (switches). A curve without points is
/// only its marks (its legend entry shows the marker).
pub struct Curve {
    pub label: String,
    pub points: Vec<(f64, f64)>,
    pub marks: Vec<(f64, f64)>,
    /// The colour; `None` takes the next one of the palette after the layers.
    pub colour: Option<RGBColor>,
    pub marker: Marker,
}

impl Curve {
    /// A line with crosses at `marks`, in the palette's next colour.
    pub fn line(label: impl Into<String>, points: Vec<(f64, f64)>, marks: Vec<(f64, f64)>) -> Curve {
        Curve { label: label.into(), points, marks, colour: None, marker: Marker::Cross }
    }
}

/// What a legend entry shows beside its label.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Swatch {
    /// A shaded set with its boundary.
    Set(RGBColor),
    Line(RGBColor),
    Dashed(RGBColor),
    Mark(RGBColor, Marker),
    /// A vertical line (switch times in a time series).
    Vertical(RGBColor),
}

#[derive(Debug, Clone, PartialEq)]
pub struct LegendEntry {
    pub label: String,
    pub swatch: Swatch,
}

/// Width in pixels that `text` takes at `px` (an estimate: the SVG is rendered by the viewer).
pub fn text_width(text: &str, px: u32) -> u32 {
    (text.chars().count() as f64 * px as f64 * 0.54).ceil() as u32
}

/// Breaks `text` into lines of at most `width` pixels at `px`, at "; " and then ", " where it can.
pub fn wrap(text: &str, width: u32, px: u32) -> Vec<String> {
    let mut lines: Vec<String> = Vec::new();
    for (k, part) in text.split("; ").enumerate() {
        let sep = if k == 0 { "" } else { "; " };
        for (m, piece) in part.split(", ").enumerate() {
            let glue = if m == 0 { sep } else { ", " };
            match lines.last_mut() {
                Some(line) if text_width(&format!("{line}{glue}{piece}"), px) <= width => {
                    line.push_str(glue);
                    line.push_str(piece);
                }
                Some(line) => {
                    line.push_str(glue.trim_end());
                    lines.push(piece.to_string());
                }
                None => lines.push(piece.to_string()),
            }
        }
    }
    lines
}

/// Draws a title and an optional subtitle (wrapped to the width) across the top of `area`;
/// returns the area below them.
pub fn draw_header<'a>(area: &Area<'a>, title: &str, subtitle: &str) -> Result<Area<'a>, String> {
    let (w, _) = area.dim_in_pixel();
    let mut y = 8i32;
    let centred = |text: &str, px: u32| ((w as i32 - text_width(text, px) as i32) / 2).max(4);
    let bold = (FONT, TITLE_PX).into_font().style(FontStyle::Bold).color(&BLACK);
    area.draw_text(title, &bold, (centred(title, TITLE_PX), y)).map_err(draw_err)?;
    y += TITLE_PX as i32 + 6;
    if !subtitle.is_empty() {
        let style = (FONT, SUBTITLE_PX).into_font().color(&RGBColor(70, 70, 70));
        for line in wrap(subtitle, w.saturating_sub(16), SUBTITLE_PX) {
            area.draw_text(&line, &style, (centred(&line, SUBTITLE_PX), y)).map_err(draw_err)?;
            y += SUBTITLE_PX as i32 + 5;
        }
        y += 1;
    }
    Ok(area.split_vertically(y as u32 + 4).1)
}

/// The width a legend column needs for `entries` (and a heading).
pub fn legend_width(heading: Option<&str>, entries: &[LegendEntry]) -> u32 {
    let widest = entries.iter().map(|e| text_width(&e.label, LEGEND_PX) + 34).max().unwrap_or(0);
    let head = heading.map(|h| text_width(h, LEGEND_PX) + 12).unwrap_or(0);
    widest.max(head) + 16
}

/// The height a legend needs.
pub fn legend_height(heading: Option<&str>, entries: &[LegendEntry]) -> u32 {
    (entries.len() as u32 + heading.is_some() as u32) * LEGEND_ROW + 16
}

/// Draws a legend in its own area (beside or below the data, so it never covers it).
pub fn draw_legend(area: &Area, heading: Option<&str>, entries: &[LegendEntry]) -> Result<(), String> {
    if entries.is_empty() {
        return Ok(());
    }
    let style = (FONT, LEGEND_PX).into_font().color(&BLACK);
    let (w, _) = area.dim_in_pixel();
    let h = legend_height(heading, entries) as i32;
    let box_w = (legend_width(heading, entries) as i32 - 8).min(w as i32 - 4).max(20);
    area.draw(&Rectangle::new([(4, 4), (4 + box_w, h - 6)], RGBColor(150, 150, 150).stroke_width(1)))
        .map_err(draw_err)?;
    let mut y = 12i32;
    if let Some(head) = heading {
        area.draw_text(head, &(FONT, LEGEND_PX).into_font().style(FontStyle::Italic).color(&BLACK), (12, y))
            .map_err(draw_err)?;
        y += LEGEND_ROW as i32;
    }
    for e in entries {
        let mid = y + LEGEND_PX as i32 / 2;
        let (x0, x1) = (12, 34);
        match e.swatch {
            Swatch::Set(c) => {
                area.draw(&Rectangle::new([(x0, mid - 6), (x1, mid + 6)], c.mix(0.25).filled())).map_err(draw_err)?;
                area.draw(&Rectangle::new([(x0, mid - 6), (x1, mid + 6)], c.stroke_width(2))).map_err(draw_err)?;
            }
            Swatch::Line(c) => {
                area.draw(&PathElement::new(vec![(x0, mid), (x1, mid)], c.stroke_width(2))).map_err(draw_err)?
            }
            Swatch::Dashed(c) => {
                for k in 0..3 {
                    let a = x0 + k * 8;
                    area.draw(&PathElement::new(vec![(a, mid), (a + 5, mid)], c.stroke_width(2))).map_err(draw_err)?;
                }
            }
            Swatch::Mark(c, m) => draw_marker(area, ((x0 + x1) / 2, mid), c, m)?,
            Swatch::Vertical(c) => {
                let x = (x0 + x1) / 2;
                area.draw(&PathElement::new(vec![(x, mid - 7), (x, mid + 7)], c.stroke_width(2))).map_err(draw_err)?
            }
        }
        area.draw_text(&e.label, &style, (x1 + 8, y)).map_err(draw_err)?;
        y += LEGEND_ROW as i32;
    }
    Ok(())
}

fn draw_marker(area: &Area, at: (i32, i32), c: RGBColor, m: Marker) -> Result<(), String> {
    match m {
        Marker::Cross => area.draw(&Cross::new(at, 6, c.stroke_width(3))).map_err(draw_err),
        Marker::Circle => area.draw(&Circle::new(at, 5, c.filled())).map_err(draw_err),
    }
}

/// Splits `area` into the data part and the legend part: a column on the right, or a band below
/// when the column would take more than 35% of the width.
pub fn split_for_legend<'a>(area: &Area<'a>, heading: Option<&str>, entries: &[LegendEntry]) -> (Area<'a>, Area<'a>) {
    let (w, h) = area.dim_in_pixel();
    let lw = legend_width(heading, entries);
    if entries.is_empty() {
        let (a, b) = area.split_horizontally(w);
        return (a, b);
    }
    if (lw as f64) <= 0.35 * w as f64 {
        area.split_horizontally(w - lw)
    } else {
        let lh = legend_height(heading, entries).min(h / 2);
        area.split_vertically(h - lh)
    }
}

/// Which plane to cut and where: axes `x` and `y`, the other axes at node `fixed[i]`.
#[derive(Debug, Clone)]
pub struct Slice {
    pub x: usize,
    pub y: usize,
    pub fixed: Vec<usize>,
}

/// The node of `axis` nearest `v` (wrapping on a periodic axis, clamped otherwise).
pub fn nearest_node(axis: &crate::grid::Axis, v: f64) -> usize {
    let t = ((v - axis.lo) / axis.spacing()).round();
    if axis.periodic {
        let n = axis.points as f64;
        (t.rem_euclid(n) as usize) % axis.points
    } else {
        t.clamp(0.0, (axis.points - 1) as f64) as usize
    }
}

impl Slice {
    /// The slice through axes `x`, `y` with the other axes at the nodes nearest `at` (the middle
    /// of their range where `at` is `None`).
    pub fn new(grid: &Grid, x: usize, y: usize, at: &[Option<f64>]) -> Slice {
        let fixed = (0..grid.ndim())
            .map(|i| {
                let a = grid.axis(i);
                match at.get(i).copied().flatten() {
                    Some(v) => nearest_node(a, v),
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

    /// The coordinate of the node each fixed axis is cut at (`None` for the plane's own axes).
    pub fn fixed_values(&self, grid: &Grid) -> Vec<Option<f64>> {
        (0..grid.ndim()).map(|i| (i != self.x && i != self.y).then(|| grid.axis(i).coord(self.fixed[i]))).collect()
    }

    /// A human description of the fixed axes, e.g. `p = 96, v = 25`.
    pub fn describe(&self, grid: &Grid, names: &[String]) -> String {
        self.fixed_values(grid)
            .iter()
            .enumerate()
            .filter_map(|(i, v)| v.map(|v| format!("{} = {}", names[i], number(v))))
            .collect::<Vec<_>>()
            .join(", ")
    }
}

/// A number as a person writes it: at most 4 decimals, no trailing zeros (`50`, `96.5714`).
pub fn number(v: f64) -> String {
    if !v.is_finite() {
        return v.to_string();
    }
    let s = format!("{v:.4}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" {
        "0".into()
    } else {
        s.to_string()
    }
}

/// A tick label: plotters picks round tick values, so `number` shows them without noise.
fn tick(v: f64) -> String {
    if v != 0.0 && (v.abs() >= 1e6 || v.abs() < 1e-3) {
        format!("{v:.2e}")
    } else {
        number(v)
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

/// The region where the piecewise-linear interpolant of a slice is `>= 0`, as polygons: runs of
/// cells inside along x joined into one rectangle, cells the zero level crosses clipped along
/// it (the same crossings `contour` draws, so the shading meets the contour exactly).
pub fn superlevel_polygons(xs: &[f64], ys: &[f64], v: &[f32]) -> Vec<Vec<(f64, f64)>> {
    let nx = xs.len();
    let mut out = Vec::new();
    for j in 0..ys.len().saturating_sub(1) {
        let mut run: Option<usize> = None;
        for i in 0..nx.saturating_sub(1) {
            let c = [
                (xs[i], ys[j], v[j * nx + i]),
                (xs[i + 1], ys[j], v[j * nx + i + 1]),
                (xs[i + 1], ys[j + 1], v[(j + 1) * nx + i + 1]),
                (xs[i], ys[j + 1], v[(j + 1) * nx + i]),
            ];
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
                    let t = (a.2 / (a.2 - b.2)) as f64;
                    poly.push((a.0 + t * (b.0 - a.0), a.1 + t * (b.1 - a.1)));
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

/// The coordinates of an axis' nodes.
pub fn node_coords(axis: &crate::grid::Axis) -> Vec<f64> {
    (0..axis.points).map(|i| axis.coord(i)).collect()
}

/// A slice panel: grids (shaded superlevel sets and zero contours) with curves over them.
pub struct SliceView<'a> {
    /// A title drawn above the panel (`None`: the figure's header says it all).
    pub title: Option<&'a str>,
    pub grid: &'a Grid,
    pub slice: &'a Slice,
    pub x_label: String,
    pub y_label: String,
    pub layers: &'a [Layer<'a>],
    pub curves: &'a [Curve],
}

/// The legend entries of a slice panel, in drawing order.
pub fn slice_legend(view: &SliceView) -> Vec<LegendEntry> {
    let mut out: Vec<LegendEntry> = view
        .layers
        .iter()
        .enumerate()
        .map(|(k, l)| LegendEntry { label: l.label.clone(), swatch: Swatch::Set(colour(k)) })
        .collect();
    for (k, c) in view.curves.iter().enumerate() {
        let col = c.colour.unwrap_or_else(|| colour(view.layers.len() + k));
        let swatch = if c.points.is_empty() { Swatch::Mark(col, c.marker) } else { Swatch::Line(col) };
        out.push(LegendEntry { label: c.label.clone(), swatch });
    }
    out
}

fn panel_title<'a>(area: &Area<'a>, title: Option<&str>) -> Result<Area<'a>, String> {
    match title {
        None => Ok(area.clone()),
        Some(t) => {
            area.draw_text(t, &(FONT, PANEL_TITLE_PX).into_font().style(FontStyle::Bold).color(&BLACK), (60, 4))
                .map_err(draw_err)?;
            Ok(area.split_vertically(PANEL_TITLE_PX + 10).1)
        }
    }
}

/// A panel's chart over `x` by `y` with its mesh drawn: the axes labelled `desc` (x, then y), ticks
/// written by `tick`, grid lines at the major ticks only. `x_label_area` is the height, in pixels,
/// under the plot for the x ticks and label.
fn panel_chart<'a, 'b>(
    area: &'a Area<'b>,
    x_label_area: u32,
    (x, y): (std::ops::Range<f64>, std::ops::Range<f64>),
    desc: (&str, &str),
) -> Result<ChartContext<'a, SVGBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>, String> {
    let mut chart = ChartBuilder::on(area)
        .margin_top(6)
        .margin_right(14)
        .margin_left(6)
        .x_label_area_size(x_label_area)
        .y_label_area_size(64)
        .build_cartesian_2d(x, y)
        .map_err(draw_err)?;
    chart
        .configure_mesh()
        .x_desc(desc.0)
        .y_desc(desc.1)
        .x_label_formatter(&|v| tick(*v))
        .y_label_formatter(&|v| tick(*v))
        .axis_desc_style((FONT, 14))
        .label_style((FONT, 12))
        .bold_line_style(GRID_LINE)
        .light_line_style(WHITE.mix(0.0))
        .draw()
        .map_err(draw_err)?;
    Ok(chart)
}

/// Draws a slice panel into `area` (no legend: see `slice_legend` and `draw_legend`).
pub fn draw_slice(area: &Area, view: &SliceView) -> Result<(), String> {
    let area = panel_title(area, view.title)?;
    let (grid, slice) = (view.grid, view.slice);
    let xs = node_coords(grid.axis(slice.x));
    let ys = node_coords(grid.axis(slice.y));
    let (mut x0, mut x1) = (xs[0], *xs.last().unwrap_or(&xs[0]));
    let (mut y0, mut y1) = (ys[0], *ys.last().unwrap_or(&ys[0]));
    // Curves that leave the grid widen the axes rather than being cut off.
    let (gx, gy) = (x1 - x0, y1 - y0);
    for &(px, py) in view.curves.iter().flat_map(|c| c.points.iter().chain(&c.marks)) {
        if px.is_finite() && py.is_finite() {
            if px < x0 || px > x1 {
                (x0, x1) = (x0.min(px - 0.02 * gx), x1.max(px + 0.02 * gx));
            }
            if py < y0 || py > y1 {
                (y0, y1) = (y0.min(py - 0.02 * gy), y1.max(py + 0.02 * gy));
            }
        }
    }
    let mut chart = panel_chart(&area, 44, (x0..x1, y0..y1), (view.x_label.as_str(), view.y_label.as_str()))?;
    for (k, layer) in view.layers.iter().enumerate() {
        let col = colour(k);
        let v = slice.extract(grid, layer.values);
        chart
            .draw_series(superlevel_polygons(&xs, &ys, &v).into_iter().map(|p| Polygon::new(p, col.mix(0.16).filled())))
            .map_err(draw_err)?;
        chart
            .draw_series(contour(&xs, &ys, &v).into_iter().map(|s| PathElement::new(s.to_vec(), col.stroke_width(2))))
            .map_err(draw_err)?;
    }
    for (k, c) in view.curves.iter().enumerate() {
        let col = c.colour.unwrap_or_else(|| colour(view.layers.len() + k));
        if !c.points.is_empty() {
            chart.draw_series(LineSeries::new(c.points.clone(), col.stroke_width(2))).map_err(draw_err)?;
        }
        match c.marker {
            Marker::Cross => chart
                .draw_series(c.marks.iter().map(|&p| Cross::new(p, 6, col.stroke_width(3))))
                .map(|_| ())
                .map_err(draw_err)?,
            Marker::Circle => chart
                .draw_series(c.marks.iter().map(|&p| Circle::new(p, 5, col.filled())))
                .map(|_| ())
                .map_err(draw_err)?,
        }
    }
    Ok(())
}

/// One curve of a time series.
pub struct Series {
    pub label: String,
    pub points: Vec<(f64, f64)>,
    pub colour: RGBColor,
    pub dashed: bool,
}

/// A time-series panel: curves against time, vertical marks at switch times.
pub struct TimePanel<'a> {
    pub title: Option<&'a str>,
    pub y_label: &'a str,
    pub series: &'a [Series],
    pub marks: &'a [f64],
    /// Draw the line `y = 0` (and keep it in range).
    pub zero_line: bool,
}

/// The legend entries of a time-series panel (a series drawn in pieces is listed once).
pub fn time_legend(panel: &TimePanel, mark_label: Option<&str>) -> Vec<LegendEntry> {
    let mut out: Vec<LegendEntry> = Vec::new();
    for s in panel.series {
        let swatch = if s.dashed { Swatch::Dashed(s.colour) } else { Swatch::Line(s.colour) };
        if !out.iter().any(|e| e.label == s.label) {
            out.push(LegendEntry { label: s.label.clone(), swatch });
        }
    }
    if let (Some(label), false) = (mark_label, panel.marks.is_empty()) {
        out.push(LegendEntry { label: label.into(), swatch: Swatch::Vertical(SWITCH_COLOUR) });
    }
    out
}

/// Draws a time-series panel into `area` (no legend: see `time_legend` and `draw_legend`).
pub fn draw_time_panel(area: &Area, panel: &TimePanel) -> Result<(), String> {
    let area = panel_title(area, panel.title)?;
    let (mut t0, mut t1, mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    for s in panel.series {
        for &(t, y) in &s.points {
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
    if panel.zero_line {
        y0 = y0.min(0.0);
        y1 = y1.max(0.0);
    }
    let pad = ((y1 - y0) * 0.06).max(1e-9 + y1.abs().max(y0.abs()) * 1e-6);
    let (y0, y1) = (y0 - pad, y1 + pad);
    let t1 = if t1 > t0 { t1 } else { t0 + 1.0 };
    let mut chart = panel_chart(&area, 40, (t0..t1, y0..y1), ("t [s]", panel.y_label))?;
    if panel.zero_line {
        chart
            .draw_series(LineSeries::new(vec![(t0, 0.0), (t1, 0.0)], BLACK.mix(0.6).stroke_width(1)))
            .map_err(draw_err)?;
    }
    for &m in panel.marks {
        chart
            .draw_series(DashedLineSeries::new(vec![(m, y0), (m, y1)], 6, 4, SWITCH_COLOUR.stroke_width(1)))
            .map_err(draw_err)?;
    }
    for s in panel.series {
        let pts: Vec<(f64, f64)> = s.points.iter().copied().filter(|p| p.0.is_finite() && p.1.is_finite()).collect();
        if s.dashed {
            chart.draw_series(DashedLineSeries::new(pts, 7, 5, s.colour.stroke_width(2))).map_err(draw_err)?;
        } else {
            chart.draw_series(LineSeries::new(pts, s.colour.stroke_width(2))).map_err(draw_err)?;
        }
    }
    Ok(())
}

/// Renders into an SVG string of `size` pixels with `draw` filling the white canvas.
pub fn render(size: (u32, u32), draw: impl FnOnce(&Area) -> Result<(), String>) -> Result<String, String> {
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, size).into_drawing_area();
        root.fill(&WHITE).map_err(draw_err)?;
        draw(&root)?;
        root.present().map_err(draw_err)?;
    }
    Ok(svg)
}

fn axis_label(names: &[String], units: &dyn Fn(&str) -> Option<String>, i: usize) -> String {
    match units(&names[i]) {
        Some(u) => format!("{} [{u}]", names[i]),
        None => names[i].clone(),
    }
}

/// A slice of several grids (contours and shading) with curves drawn over it, a title, a
/// subtitle naming the fixed axes, and the legend beside the data.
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
    let subtitle = slice.describe(grid, names);
    let subtitle = if subtitle.is_empty() { String::new() } else { format!("slice at {subtitle}") };
    let view = SliceView {
        title: None,
        grid,
        slice,
        x_label: axis_label(names, units, slice.x),
        y_label: axis_label(names, units, slice.y),
        layers,
        curves,
    };
    render(size, |root| {
        let body = draw_header(root, title, &subtitle)?;
        let legend = slice_legend(&view);
        let heading = (!layers.is_empty()).then_some(SET_HEADING);
        let (data, side) = split_for_legend(&body, heading, &legend);
        draw_slice(&data, &view)?;
        draw_legend(&side, heading, &legend)
    })
}

/// The heading of a legend of sets.
pub const SET_HEADING: &str = "shaded: value ≥ 0; line: = 0";

/// Time series: several labelled curves against time, with vertical marks (switch times).
pub fn time_series_svg(
    title: &str,
    y_label: &str,
    series: &[(String, Vec<(f64, f64)>)],
    marks: &[f64],
    zero_line: bool,
    size: (u32, u32),
) -> Result<String, String> {
    let series: Vec<Series> = series
        .iter()
        .enumerate()
        .map(|(k, (label, pts))| Series { label: label.clone(), points: pts.clone(), colour: colour(k), dashed: false })
        .collect();
    let panel = TimePanel { title: None, y_label, series: &series, marks, zero_line };
    render(size, |root| {
        let body = draw_header(root, title, "")?;
        let legend = time_legend(&panel, Some("switch"));
        let (data, side) = split_for_legend(&body, None, &legend);
        draw_time_panel(&data, &panel)?;
        draw_legend(&side, None, &legend)
    })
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
        // The shading is the interpolant's superlevel set: its area is the disc's, to within the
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
        assert!((area - disc).abs() < 0.03 * disc, "shaded area {area}, the disc's {disc}");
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
                    assert!(covers(x, y), "node ({x}, {y}) inside the disc is not shaded");
                }
            }
        }
    }

    #[test]
    fn periodic_axes_wrap_when_snapping() {
        let a = Axis { lo: 0.0, hi: 10.0, points: 10, periodic: true };
        assert_eq!(nearest_node(&a, 9.8), 0);
        assert_eq!(nearest_node(&a, -1.1), 9);
        assert_eq!(nearest_node(&a, 4.4), 4);
        let b = Axis { lo: 0.0, hi: 10.0, points: 11, periodic: false };
        assert_eq!(nearest_node(&b, 12.0), 10);
        assert_eq!(number(50.0), "50");
        assert_eq!(number(-0.00001), "0");
        assert_eq!(number(2.5), "2.5");
    }

    #[test]
    fn long_subtitles_wrap_at_separators() {
        let text = "701 samples to t = 13.99 s, 1 switch; sets sliced at theta = -1.1494, v = 3.9474";
        let lines = wrap(text, text_width("sets sliced at theta = -1.1494,", 13), 13);
        assert_eq!(
            lines,
            ["701 samples to t = 13.99 s,", "1 switch;", "sets sliced at theta = -1.1494,", "v = 3.9474"]
        );
        assert_eq!(wrap(text, 10_000, 13), [text]);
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
            &[Curve::line("run", vec![(1.0, 1.0), (2.0, 3.0)], vec![(2.0, 3.0)])],
            (640, 480),
        )
        .unwrap();
        assert!(svg.starts_with("<svg") && svg.contains("a [m]"), "{svg}");
        assert!(svg.contains(">safe<") || svg.contains("safe\n"), "legend missing");
        assert!(svg.contains("c = 7"));
    }
}
