//! Time-series panels: curves against time, switch times marked.
//!
//! Owns: drawing labelled curves against time (solid or dashed), vertical marks at switch times,
//! the line `y = 0` and, for a constraint, the band below it where the constraint is violated,
//! and their legend entries. It must not compute the series: `figures` and `demo` do.

use plotters::prelude::*;

use super::legend::{self, LegendEntry, Swatch};
use super::{
    draw_err, draw_header, panel_chart, panel_title, render, Area, SWITCH_COLOUR, VIOLATED_EDGE, VIOLATED_FILL,
};

/// The line `y = 0` where no band is filled below it.
const ZERO_LINE: RGBColor = RGBColor(110, 110, 110);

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
    /// Fill the band `y < 0` as a violated constraint, with this legend label.
    pub negative: Option<&'a str>,
}

/// The legend entries of a time-series panel (a series drawn in pieces is listed once).
pub fn time_legend(panel: &TimePanel, mark_label: Option<&str>) -> Vec<LegendEntry> {
    let mut out: Vec<LegendEntry> = Vec::new();
    if let Some(label) = panel.negative {
        out.push(LegendEntry::new(label, Swatch::Region { fill: VIOLATED_FILL, edge: VIOLATED_EDGE, dashed: false }));
    }
    for s in panel.series {
        let swatch = if s.dashed { Swatch::Dashed(s.colour) } else { Swatch::Line(s.colour) };
        if !out.iter().any(|e| e.label == s.label) {
            out.push(LegendEntry::new(s.label.clone(), swatch));
        }
    }
    if let (Some(label), false) = (mark_label, panel.marks.is_empty()) {
        out.push(LegendEntry::new(label, Swatch::Vertical(SWITCH_COLOUR)));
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
    if panel.zero_line || panel.negative.is_some() {
        y0 = y0.min(0.0);
        y1 = y1.max(0.0);
    }
    let pad = ((y1 - y0) * 0.06).max(1e-9 + y1.abs().max(y0.abs()) * 1e-6);
    let (y0, y1) = (y0 - pad, y1 + pad);
    let t1 = if t1 > t0 { t1 } else { t0 + 1.0 };
    let mut chart = panel_chart(&area, 40, (t0..t1, y0..y1), ("t [s]", panel.y_label))?;
    if panel.negative.is_some() && y0 < 0.0 {
        chart
            .draw_series(std::iter::once(Rectangle::new([(t0, y0), (t1, 0.0)], VIOLATED_FILL.filled())))
            .map_err(draw_err)?;
        chart
            .draw_series(LineSeries::new(vec![(t0, 0.0), (t1, 0.0)], VIOLATED_EDGE.stroke_width(1)))
            .map_err(draw_err)?;
    } else if panel.zero_line {
        chart.draw_series(LineSeries::new(vec![(t0, 0.0), (t1, 0.0)], ZERO_LINE.stroke_width(1))).map_err(draw_err)?;
    }
    for &m in panel.marks {
        chart
            .draw_series(DashedLineSeries::new(vec![(m, y0), (m, y1)], 6, 4, SWITCH_COLOUR.stroke_width(1)))
            .map_err(draw_err)?;
    }
    for s in panel.series {
        for pts in super::pieces(&s.points) {
            if s.dashed {
                chart.draw_series(DashedLineSeries::new(pts, 7, 5, s.colour.stroke_width(2))).map_err(draw_err)?;
            } else {
                chart.draw_series(LineSeries::new(pts, s.colour.stroke_width(2))).map_err(draw_err)?;
            }
        }
    }
    Ok(())
}

/// A time-series figure: one panel under a title and subtitle, its legend beside it.
pub fn time_series_svg(title: &str, subtitle: &str, panel: &TimePanel, size: (u32, u32)) -> Result<String, String> {
    render(size, |root| {
        let body = draw_header(root, title, subtitle)?;
        let entries = time_legend(panel, Some("switch"));
        let (data, side) = legend::split_for_legend(&body, &entries);
        draw_time_panel(&data, panel)?;
        legend::draw_legend(&side, &entries)
    })
}
