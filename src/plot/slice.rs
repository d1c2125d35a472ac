//! A slice panel: regions filled behind, sets as boundaries with their inside ticked, curves over.
//!
//! Owns: the drawing of one 2-D cut of value grids and of the regions behind them (where a
//! function of the plane is `>= 0`, filled over the panel's whole range: a mode's region, where a
//! constraint is violated), curves and marked points over them, and the legend entries that say
//! what each is and when a listed set or region is empty in the slice or covers all of it. It
//! must not choose the slice or the sets: `figures` does.

use plotters::prelude::*;

use super::hatch::hatch_strokes;
use super::legend::{LegendEntry, Marker, Swatch};
use super::marching::{contour_lines, interpolate, superlevel_polygons};
use super::ticks::{boundary_ticks, TickStyle};
use super::{colour, draw_err, draw_header, legend, node_coords, panel_chart, panel_title, render, Area, Slice};
use crate::grid::Grid;

/// One value grid to draw: its zero level as a line, its inside (`>= 0`) ticked, or hatched
/// right across when it is the set a figure is about.
pub struct Layer<'a> {
    pub label: String,
    pub values: &'a [f32],
    pub hatched: bool,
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

/// A region filled behind the sets: where `value(x, y) >= 0` over the panel's whole range (not
/// only the grid's), with its edge, the zero level, drawn over every fill.
pub struct Region<'a> {
    pub label: String,
    /// A line under the label (what `value` is, in words).
    pub note: Option<String>,
    pub value: Box<dyn Fn(f64, f64) -> f64 + 'a>,
    pub fill: RGBColor,
    pub edge: RGBColor,
    pub dashed: bool,
}

/// A slice panel: regions, grids and curves.
pub struct SliceView<'a> {
    /// A title drawn above the panel (`None`: the figure's header says it all).
    pub title: Option<&'a str>,
    pub grid: &'a Grid,
    pub slice: &'a Slice,
    pub x_label: String,
    pub y_label: String,
    pub regions: &'a [Region<'a>],
    pub layers: &'a [Layer<'a>],
    pub curves: &'a [Curve],
    /// Frame the curves and the sets' boundaries rather than the whole grid.
    pub fit: bool,
    /// One unit is as long on both axes (the two states share a unit).
    pub same_scale: bool,
}

/// The heading of a legend's sets, and the note under it (when a set is hatched, the second).
pub const SET_HEADING: &str = "sets (value ≥ 0)";
pub const SET_NOTE: &str = "line: boundary; ticks: inside";
pub const SET_NOTE_HATCHED: &str = "line: boundary\nticks or hatching: inside";
/// The note of a listed set or region with nothing in the slice, and of one that fills it.
const EMPTY_NOTE: &str = "empty in this slice";
const WHOLE_NOTE: &str = "all of this slice";

/// The colour of the first hatched set (the one a figure is about), kept out of the others'.
const HATCHED_COLOUR: RGBColor = RGBColor(204, 121, 167);

/// Each layer's colour: the first hatched one in `HATCHED_COLOUR`, the others in the palette's
/// order without it.
fn layer_colours(layers: &[Layer]) -> Vec<RGBColor> {
    let mut palette = (0..).map(colour).filter(|c| *c != HATCHED_COLOUR);
    let mut hatched_taken = false;
    layers
        .iter()
        .map(|l| {
            if l.hatched && !hatched_taken {
                hatched_taken = true;
                HATCHED_COLOUR
            } else {
                palette.next().unwrap_or(HATCHED_COLOUR)
            }
        })
        .collect()
}

/// The hatch of a hatched set: its angle in degrees and the pixels between strokes.
const HATCH_ANGLE: f64 = 45.0;
const HATCH_SPACING: f64 = 5.0;

/// Samples per axis of a region over the panel.
const REGION_SAMPLES: usize = 201;

/// How much of the slice a set or region covers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Coverage {
    Empty,
    Part,
    Whole,
}

fn coverage(values: &[f32]) -> Coverage {
    let inside = values.iter().filter(|v| **v >= 0.0).count();
    match inside {
        0 => Coverage::Empty,
        n if n == values.len() => Coverage::Whole,
        _ => Coverage::Part,
    }
}

fn coverage_note(c: Coverage) -> Option<String> {
    match c {
        Coverage::Empty => Some(EMPTY_NOTE.into()),
        Coverage::Whole => Some(WHOLE_NOTE.into()),
        Coverage::Part => None,
    }
}

type Ranges = (std::ops::Range<f64>, std::ops::Range<f64>);

/// The smallest box holding `points` (finite ones), if any.
fn bounds(points: impl Iterator<Item = (f64, f64)>) -> Option<(f64, f64, f64, f64)> {
    points.filter(|p| p.0.is_finite() && p.1.is_finite()).fold(None, |b, p| {
        Some(match b {
            None => (p.0, p.0, p.1, p.1),
            Some((x0, x1, y0, y1)) => (x0.min(p.0), x1.max(p.0), y0.min(p.1), y1.max(p.1)),
        })
    })
}

/// The panel's ranges: the grid's extent in the plane, widened where a curve leaves it; with
/// `fit`, only the curves and the sets' boundaries, with a margin.
fn slice_range(view: &SliceView) -> Ranges {
    let (grid, slice) = (view.grid, view.slice);
    let xs = node_coords(grid.axis(slice.x));
    let ys = node_coords(grid.axis(slice.y));
    let (mut x0, mut x1) = (xs[0], *xs.last().unwrap_or(&xs[0]));
    let (mut y0, mut y1) = (ys[0], *ys.last().unwrap_or(&ys[0]));
    let (gx, gy) = (x1 - x0, y1 - y0);
    let curve_points = || view.curves.iter().flat_map(|c| c.points.iter().chain(&c.marks)).copied();
    for (px, py) in curve_points() {
        if px.is_finite() && py.is_finite() {
            if px < x0 || px > x1 {
                (x0, x1) = (x0.min(px - 0.02 * gx), x1.max(px + 0.02 * gx));
            }
            if py < y0 || py > y1 {
                (y0, y1) = (y0.min(py - 0.02 * gy), y1.max(py + 0.02 * gy));
            }
        }
    }
    if view.fit {
        let boundaries: Vec<(f64, f64)> = view
            .layers
            .iter()
            .flat_map(|l| contour_lines(&xs, &ys, &slice.extract(grid, l.values)).into_iter().flatten())
            .collect();
        if let Some((bx0, bx1, by0, by1)) = bounds(curve_points().chain(boundaries)) {
            let (mx, my) = (0.06 * (bx1 - bx0) + 0.02 * gx, 0.06 * (by1 - by0) + 0.02 * gy);
            (x0, x1) = ((bx0 - mx).max(x0), (bx1 + mx).min(x1));
            (y0, y1) = ((by0 - my).max(y0), (by1 + my).min(y1));
        }
    }
    (x0..x1, y0..y1)
}

/// `range` widened on one axis so that a unit is as many pixels on both, for a plot `w` by `h`.
fn same_scale(range: Ranges, (w, h): (f64, f64)) -> Ranges {
    let (x, y) = range;
    let (per_x, per_y) = ((x.end - x.start) / w.max(1.0), (y.end - y.start) / h.max(1.0));
    let widen = |r: std::ops::Range<f64>, to: f64| {
        let (mid, half) = ((r.start + r.end) / 2.0, to / 2.0);
        mid - half..mid + half
    };
    if per_x > per_y {
        (x, widen(y, per_x * h))
    } else {
        (widen(x, per_y * w), y)
    }
}

/// A region sampled over the panel's range: the sample coordinates and values.
fn sample_region(
    region: &Region,
    range: &(std::ops::Range<f64>, std::ops::Range<f64>),
) -> (Vec<f64>, Vec<f64>, Vec<f32>) {
    let axis = |r: &std::ops::Range<f64>| -> Vec<f64> {
        (0..REGION_SAMPLES).map(|i| r.start + (r.end - r.start) * i as f64 / (REGION_SAMPLES - 1) as f64).collect()
    };
    let (xs, ys) = (axis(&range.0), axis(&range.1));
    // A function that is not finite somewhere (a constraint dividing by a state) stays drawable:
    // NaN counts as outside, infinities as far inside or outside.
    let sample = |x: f64, y: f64| match (region.value)(x, y) {
        v if v.is_nan() => -1.0,
        v => v.clamp(-1e30, 1e30) as f32,
    };
    let values = ys.iter().flat_map(|&y| xs.iter().map(move |&x| sample(x, y))).collect();
    (xs, ys, values)
}

/// The legend entries of a slice panel, in drawing order: regions, sets, curves.
pub fn slice_legend(view: &SliceView) -> Vec<LegendEntry> {
    let mut out = Vec::new();
    let range = slice_range(view);
    for r in view.regions {
        let (_, _, v) = sample_region(r, &range);
        let swatch = Swatch::Region { fill: r.fill, edge: r.edge, dashed: r.dashed };
        let lines: Vec<String> = r.note.iter().cloned().chain(coverage_note(coverage(&v))).collect();
        let note = (!lines.is_empty()).then(|| lines.join("\n"));
        out.push(LegendEntry::new(r.label.clone(), swatch).with_note(note));
    }
    if !view.layers.is_empty() {
        let note = if view.layers.iter().any(|l| l.hatched) { SET_NOTE_HATCHED } else { SET_NOTE };
        out.push(LegendEntry::new(SET_HEADING, Swatch::Heading).with_note(Some(note.into())));
    }
    let colours = layer_colours(view.layers);
    for (k, l) in view.layers.iter().enumerate() {
        let swatch = if l.hatched {
            Swatch::Hatched { colour: colours[k], angle: HATCH_ANGLE }
        } else {
            Swatch::Set { colour: colours[k], angle: TickStyle::of_layer(k).angle }
        };
        let note = coverage_note(coverage(&view.slice.extract(view.grid, l.values)));
        out.push(LegendEntry::new(l.label.clone(), swatch).with_note(note));
    }
    for (k, c) in view.curves.iter().enumerate() {
        let col = c.colour.unwrap_or_else(|| colour(view.layers.len() + k));
        let swatch = if c.points.is_empty() { Swatch::Mark(col, c.marker) } else { Swatch::Line(col) };
        out.push(LegendEntry::new(c.label.clone(), swatch));
    }
    out
}

/// Draws a slice panel into `area` (no legend: see `slice_legend` and `draw_legend`).
pub fn draw_slice(area: &Area, view: &SliceView) -> Result<(), String> {
    let area = panel_title(area, view.title)?;
    let (grid, slice) = (view.grid, view.slice);
    let xs = node_coords(grid.axis(slice.x));
    let ys = node_coords(grid.axis(slice.y));
    let mut range = slice_range(view);
    if view.same_scale {
        // The plot inside the panel: the panel less the label areas and margins of `panel_chart`.
        let (w, h) = area.dim_in_pixel();
        range = same_scale(range, (w as f64 - 84.0, h as f64 - 50.0));
    }
    let mut chart = panel_chart(&area, 44, range.clone(), (view.x_label.as_str(), view.y_label.as_str()))?;

    // Pixels and data: the ticks are placed in pixels, so they look the same on every axis scale.
    let (px, py) = chart.plotting_area().get_pixel_range();
    let (x0, x1, y0, y1) = (range.0.start, range.0.end, range.1.start, range.1.end);
    let (sx, sy) = ((px.end - px.start) as f64 / (x1 - x0), (py.end - py.start) as f64 / (y1 - y0));
    let to_px = |p: (f64, f64)| (px.start as f64 + (p.0 - x0) * sx, py.end as f64 - (p.1 - y0) * sy);
    let to_data = |p: (f64, f64)| (x0 + (p.0 - px.start as f64) / sx, y0 + (py.end as f64 - p.1) / sy);

    // Regions: every fill, then every edge over the fills.
    let sampled: Vec<_> = view.regions.iter().map(|r| sample_region(r, &range)).collect();
    for (r, (rx, ry, v)) in view.regions.iter().zip(&sampled) {
        chart
            .draw_series(superlevel_polygons(rx, ry, v).into_iter().map(|p| Polygon::new(p, r.fill.filled())))
            .map_err(draw_err)?;
    }
    for (r, (rx, ry, v)) in view.regions.iter().zip(&sampled) {
        for line in contour_lines(rx, ry, v) {
            if r.dashed {
                chart.draw_series(DashedLineSeries::new(line, 7, 5, r.edge.stroke_width(2))).map_err(draw_err)?;
            } else {
                chart.draw_series(LineSeries::new(line, r.edge.stroke_width(1))).map_err(draw_err)?;
            }
        }
    }

    // Sets: the inside ticked (or hatched), then the boundary over it. Earlier boundaries are
    // wider, so one that coincides with a later one still shows on both sides of it.
    let frame = (px.start as f64, py.start as f64, px.end as f64, py.end as f64);
    let colours = layer_colours(view.layers);
    for (k, layer) in view.layers.iter().enumerate() {
        let col = colours[k];
        let v = slice.extract(grid, layer.values);
        let lines = contour_lines(&xs, &ys, &v);
        let value = |qx: f64, qy: f64| {
            let (x, y) = to_data((qx, qy));
            interpolate(&xs, &ys, &v, x, y)
        };
        let strokes = if layer.hatched {
            hatch_strokes(frame, HATCH_ANGLE, HATCH_SPACING, &value)
        } else {
            let in_px: Vec<Vec<(f64, f64)>> = lines.iter().map(|l| l.iter().map(|&p| to_px(p)).collect()).collect();
            boundary_ticks(&in_px, TickStyle::of_layer(k), &value)
        };
        let stroke = |[a, b]: [(f64, f64); 2]| PathElement::new(vec![to_data(a), to_data(b)], col.stroke_width(1));
        chart.draw_series(strokes.into_iter().map(stroke)).map_err(draw_err)?;
        let width = (2 + view.layers.len() - 1 - k).min(5) as u32;
        for line in lines {
            chart.draw_series(LineSeries::new(line, col.stroke_width(width))).map_err(draw_err)?;
        }
    }

    for (k, c) in view.curves.iter().enumerate() {
        let col = c.colour.unwrap_or_else(|| colour(view.layers.len() + k));
        if !c.points.is_empty() {
            for piece in super::pieces(&c.points) {
                chart.draw_series(LineSeries::new(piece, col.stroke_width(2))).map_err(draw_err)?;
            }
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

/// A slice of several grids over regions, with curves drawn over it, a title, a subtitle, and
/// the legend beside the data.
pub fn slice_svg(title: &str, subtitle: &str, view: &SliceView, size: (u32, u32)) -> Result<String, String> {
    render(size, |root| {
        let body = draw_header(root, title, subtitle)?;
        let entries = slice_legend(view);
        let (data, side) = legend::split_for_legend(&body, &entries);
        draw_slice(&data, view)?;
        legend::draw_legend(&side, &entries)
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::Axis;

    fn grid() -> Grid {
        Grid::new(vec![Axis { lo: 0.0, hi: 10.0, points: 11, periodic: false }; 3], 10_000).unwrap()
    }

    #[test]
    fn a_slice_draws_its_regions_sets_and_curves_and_says_what_is_empty() {
        let g = grid();
        let half = g.sample(|x| 5.0 - x[0] + 0.1 * x[2]);
        let none = g.sample(|_| -1.0);
        let all = g.sample(|_| 1.0);
        let s = Slice::new(&g, 0, 1, &[None, None, Some(7.2)]);
        let regions = [Region {
            label: "right".into(),
            note: None,
            value: Box::new(|x, _| x - 6.0),
            fill: RGBColor(200, 220, 240),
            edge: crate::plot::GUARD_EDGE,
            dashed: true,
        }];
        let layers = [
            Layer { label: "half".into(), values: &half, hatched: false },
            Layer { label: "nothing".into(), values: &none, hatched: true },
            Layer { label: "everything".into(), values: &all, hatched: false },
        ];
        let curves = [Curve::line("run", vec![(1.0, 1.0), (12.0, 3.0)], vec![(2.0, 3.0)])];
        let view = SliceView {
            title: None,
            grid: &g,
            slice: &s,
            x_label: "a [m]".into(),
            y_label: "b".into(),
            regions: &regions,
            layers: &layers,
            curves: &curves,
            fit: false,
            same_scale: false,
        };
        let legend = slice_legend(&view);
        let note = |label: &str| legend.iter().find(|e| e.label == label).and_then(|e| e.note.clone());
        assert_eq!(note("half"), None);
        assert_eq!(note("nothing").as_deref(), Some(EMPTY_NOTE));
        assert_eq!(note("everything").as_deref(), Some(WHOLE_NOTE));
        assert_eq!(note("right"), None, "the region lies partly in the slice");
        assert!(legend.iter().any(|e| e.label == SET_HEADING));
        let svg = slice_svg("test", "slice at c = 7", &view, (640, 480)).unwrap();
        assert!(svg.starts_with("<svg") && svg.contains("a [m]"), "{svg}");
        assert!(svg.contains("empty in this slice") && svg.contains("slice at c = 7"));
        // The region is filled in its colour; no fill is translucent.
        assert!(svg.contains("fill=\"#C8DCF0\""), "the region's fill is drawn");
        assert!(!svg.contains("fill-opacity=\"0.") && !svg.contains("opacity=\"0."), "nothing is blended");
    }

    /// A region's function may be undefined or infinite somewhere: those points are drawn as
    /// outside (NaN) or far inside or outside, never as a coordinate the SVG cannot hold.
    #[test]
    fn a_region_that_is_not_finite_somewhere_still_draws() {
        let g = grid();
        let s = Slice::new(&g, 0, 1, &[]);
        let regions = [Region {
            label: "log".into(),
            note: None,
            value: Box::new(|x, _| (x - 5.0).ln()),
            fill: RGBColor(200, 220, 240),
            edge: crate::plot::GUARD_EDGE,
            dashed: false,
        }];
        let view = SliceView {
            title: None,
            grid: &g,
            slice: &s,
            x_label: "a".into(),
            y_label: "b".into(),
            regions: &regions,
            layers: &[],
            curves: &[],
            fit: false,
            same_scale: true,
        };
        let svg = slice_svg("test", "", &view, (500, 400)).unwrap();
        assert!(!svg.contains("NaN") && !svg.contains("inf"), "a coordinate is not finite");
        assert!(svg.contains("fill=\"#C8DCF0\""), "the region where ln(x - 5) >= 0 is drawn");
    }
}
