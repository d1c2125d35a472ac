//! Pictures of level sets and trajectories, as SVG (plotters).
//!
//! Owns: the drawing primitives of every figure: 2-D slices of value grids (`slice`: each set's
//! zero level as a line with ticks on its inside, regions filled behind them, curves and marked
//! points over them), time-series panels (`time`), legends placed beside the data, never on it
//! (`legend`), and the geometry they share: zero levels by marching squares (`marching`), the
//! ticks that mark a boundary's inside (`ticks`) and the hatching of a set that matters most
//! (`hatch`). Every colour drawn is opaque and has a legend
//! entry, so overlapping sets never blend into a colour the legend does not show. It must not
//! compute sets, run simulations or know which grids a figure shows: `figures` composes.

mod hatch;
mod legend;
mod marching;
mod slice;
mod ticks;
mod time;

use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;

use crate::grid::{Grid, MAX_AXES};

pub use hatch::hatch_strokes;
pub use legend::{draw_legend, legend_height, legend_width, split_for_legend, LegendEntry, Marker, Swatch};
pub use marching::{contour, contour_lines, interpolate, superlevel_polygons};
pub use slice::{
    draw_slice, slice_legend, slice_svg, Curve, Layer, Region, SliceView, SET_HEADING, SET_NOTE, SET_NOTE_HATCHED,
};
pub use ticks::{boundary_ticks, TickStyle};
pub use time::{draw_time_panel, time_legend, time_series_svg, Series, TimePanel};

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

/// `points` cut into the pieces between its non-finite points: a curve lifts the pen there (a
/// jump at a reset, a wrap of a periodic state).
pub fn pieces(points: &[(f64, f64)]) -> Vec<Vec<(f64, f64)>> {
    points
        .split(|p| !(p.0.is_finite() && p.1.is_finite()))
        .filter(|piece| !piece.is_empty())
        .map(|piece| piece.to_vec())
        .collect()
}

/// The colour of layer or series `i`.
pub fn colour(i: usize) -> RGBColor {
    PALETTE[i % PALETTE.len()]
}

/// The colour of marked switch points and switch times.
pub const SWITCH_COLOUR: RGBColor = RGBColor(200, 0, 40);
/// The run of the nominal controller without a filter, drawn beside the filtered ones.
pub const UNFILTERED_COLOUR: RGBColor = RGBColor(150, 150, 150);
/// Where a mode's constraint is violated: the fill and its edge.
pub const VIOLATED_FILL: RGBColor = RGBColor(250, 210, 210);
pub const VIOLATED_EDGE: RGBColor = RGBColor(190, 30, 30);
/// The edge of a mode's region: the guard, dashed.
pub const GUARD_EDGE: RGBColor = RGBColor(70, 70, 70);
/// Pale fills of the modes' regions (where a guard into the mode holds), one per mode in turn.
const MODE_TINTS: [RGBColor; 4] =
    [RGBColor(221, 231, 243), RGBColor(241, 234, 212), RGBColor(223, 240, 225), RGBColor(237, 226, 242)];

/// The fill of the `i`-th mode region.
pub fn mode_tint(i: usize) -> RGBColor {
    MODE_TINTS[i % MODE_TINTS.len()]
}

const GRID_LINE: RGBColor = RGBColor(225, 225, 225);
const FONT: &str = "sans-serif";
const TITLE_PX: u32 = 18;
const SUBTITLE_PX: u32 = 13;
const PANEL_TITLE_PX: u32 = 15;

/// The drawing surface of every figure.
pub type Area<'a> = DrawingArea<SVGBackend<'a>, Shift>;

fn draw_err<E: std::fmt::Display>(e: E) -> String {
    e.to_string()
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

    /// A state on the slice: the fixed axes at their nodes, the plane's axes at `(x, y)`.
    pub fn state(&self, grid: &Grid, x: f64, y: f64) -> Vec<f64> {
        let mut s: Vec<f64> = self.fixed_values(grid).iter().map(|v| v.unwrap_or(0.0)).collect();
        s[self.x] = x;
        s[self.y] = y;
        s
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

/// The coordinates of an axis' nodes.
pub fn node_coords(axis: &crate::grid::Axis) -> Vec<f64> {
    (0..axis.points).map(|i| axis.coord(i)).collect()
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

/// The chart every panel draws into: data coordinates on both axes.
type PanelChart<'a, 'b> = ChartContext<'a, SVGBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// A panel's chart over `x` by `y` with its mesh drawn: the axes labelled `desc` (x, then y), ticks
/// written by `tick`, grid lines at the major ticks only. `x_label_area` is the height, in pixels,
/// under the plot for the x ticks and label.
fn panel_chart<'a, 'b>(
    area: &'a Area<'b>,
    x_label_area: u32,
    (x, y): (std::ops::Range<f64>, std::ops::Range<f64>),
    desc: (&str, &str),
) -> Result<PanelChart<'a, 'b>, String> {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::Axis;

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
    fn slices_snap_to_nodes_and_give_states_on_the_plane() {
        let g = Grid::new(vec![Axis { lo: 0.0, hi: 10.0, points: 11, periodic: false }; 3], 10_000).unwrap();
        let vals = g.sample(|x| 5.0 - x[0] + 0.1 * x[2]);
        let s = Slice::new(&g, 0, 1, &[None, None, Some(7.2)]);
        assert_eq!(s.fixed, vec![5, 5, 7]);
        let plane = s.extract(&g, &vals);
        assert_eq!(plane[3], (5.0 - 3.0 + 0.7) as f32);
        assert_eq!(s.state(&g, 1.5, 2.5), vec![1.5, 2.5, 7.0]);
        assert_eq!(s.describe(&g, &["a".into(), "b".into(), "c".into()]), "c = 7");
    }
}
