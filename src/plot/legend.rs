//! Legends: what each colour, line and mark of a figure means, in a box beside the data.
//!
//! Owns: legend entries (a swatch drawn as the thing it stands for, a label, and an optional
//! note under it, such as "empty in this slice"), their size, and where a legend goes (a column
//! on the right, or a band below when a column would crowd the data). It must not decide what a
//! figure lists: `slice`, `time` and `figures` build the entries.

use plotters::prelude::*;

use super::{draw_err, text_width, Area, FONT};

const LEGEND_PX: u32 = 13;
const NOTE_PX: u32 = 12;
const LEGEND_ROW: u32 = 19;
const NOTE_ROW: u32 = 15;
const NOTE_COLOUR: RGBColor = RGBColor(90, 90, 90);

/// How a curve's marked points are drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Marker {
    Cross,
    Circle,
}

/// What a legend entry shows beside its label.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Swatch {
    /// A set: its boundary with ticks leaning `angle` degrees into it.
    Set {
        colour: RGBColor,
        angle: f64,
    },
    /// A hatched set: strokes at `angle` degrees across it, and its boundary.
    Hatched {
        colour: RGBColor,
        angle: f64,
    },
    /// A filled region with its edge (dashed or solid).
    Region {
        fill: RGBColor,
        edge: RGBColor,
        dashed: bool,
    },
    Line(RGBColor),
    Dashed(RGBColor),
    Mark(RGBColor, Marker),
    /// A vertical line (switch times in a time series).
    Vertical(RGBColor),
    /// No swatch: the label heads the entries below it.
    Heading,
}

#[derive(Debug, Clone, PartialEq)]
pub struct LegendEntry {
    pub label: String,
    /// Smaller lines under the label (`\n` between them).
    pub note: Option<String>,
    pub swatch: Swatch,
}

impl LegendEntry {
    pub fn new(label: impl Into<String>, swatch: Swatch) -> LegendEntry {
        LegendEntry { label: label.into(), note: None, swatch }
    }

    /// The same entry with `note` under its label.
    pub fn with_note(self, note: Option<String>) -> LegendEntry {
        LegendEntry { note, ..self }
    }

    fn note_lines(&self) -> impl Iterator<Item = &str> {
        self.note.as_deref().into_iter().flat_map(|n| n.split('\n'))
    }

    fn height(&self) -> u32 {
        LEGEND_ROW + NOTE_ROW * self.note_lines().count() as u32
    }
}

/// Where an entry's text starts, from the legend's left edge.
fn text_left(e: &LegendEntry) -> u32 {
    if e.swatch == Swatch::Heading {
        12
    } else {
        42
    }
}

/// The width a legend column needs for `entries`.
pub fn legend_width(entries: &[LegendEntry]) -> u32 {
    let widest = |e: &LegendEntry| {
        let note = e.note_lines().map(|n| text_width(n, NOTE_PX)).max().unwrap_or(0);
        text_left(e) + text_width(&e.label, LEGEND_PX).max(note)
    };
    entries.iter().map(widest).max().unwrap_or(0) + 16
}

/// The height a legend needs.
pub fn legend_height(entries: &[LegendEntry]) -> u32 {
    entries.iter().map(LegendEntry::height).sum::<u32>() + 16
}

fn draw_marker(area: &Area, at: (i32, i32), c: RGBColor, m: Marker) -> Result<(), String> {
    match m {
        Marker::Cross => area.draw(&Cross::new(at, 6, c.stroke_width(3))).map_err(draw_err),
        Marker::Circle => area.draw(&Circle::new(at, 5, c.filled())).map_err(draw_err),
    }
}

fn draw_swatch(area: &Area, swatch: Swatch, (x0, x1): (i32, i32), mid: i32) -> Result<(), String> {
    let line = |pts: Vec<(i32, i32)>, c: RGBColor, w: u32| area.draw(&PathElement::new(pts, c.stroke_width(w)));
    match swatch {
        Swatch::Set { colour, angle } => {
            // The boundary along the top, its ticks hanging into the set below.
            let top = mid - 5;
            line(vec![(x0, top), (x1, top)], colour, 2).map_err(draw_err)?;
            let (sin, cos) = angle.to_radians().sin_cos();
            for k in 0..4 {
                let x = x0 + 3 + 5 * k;
                let end = (x as f64 + 8.0 * cos, top as f64 + 8.0 * sin);
                line(vec![(x, top), (end.0.round() as i32, end.1.round() as i32)], colour, 1).map_err(draw_err)?;
            }
        }
        Swatch::Hatched { colour, angle } => {
            // Strokes rising at `angle` across the box, clipped to its width, then its outline.
            let (top, bottom) = (mid - 6, mid + 6);
            let run = 12.0 / angle.to_radians().tan();
            let (left, right) = (x0 as f64, x1 as f64);
            let mut start = left - run.abs();
            while start < right {
                // x(t) = start + run t from the bottom (t = 0) to the top (t = 1), kept in the box.
                let (lo, hi) = if run.abs() < 1e-9 {
                    if (left..=right).contains(&start) {
                        (0.0, 1.0)
                    } else {
                        (1.0, 0.0)
                    }
                } else {
                    let (ta, tb) = ((left - start) / run, (right - start) / run);
                    (ta.min(tb).max(0.0), ta.max(tb).min(1.0))
                };
                if lo < hi {
                    let at = |t: f64| ((start + run * t).round() as i32, (bottom as f64 - 12.0 * t).round() as i32);
                    line(vec![at(lo), at(hi)], colour, 1).map_err(draw_err)?;
                }
                start += 5.0;
            }
            let corners = [(x0, top), (x1, top), (x1, bottom), (x0, bottom), (x0, top)];
            line(corners.to_vec(), colour, 2).map_err(draw_err)?;
        }
        Swatch::Region { fill, edge, dashed } => {
            area.draw(&Rectangle::new([(x0, mid - 6), (x1, mid + 6)], fill.filled())).map_err(draw_err)?;
            let corners = [(x0, mid - 6), (x1, mid - 6), (x1, mid + 6), (x0, mid + 6), (x0, mid - 6)];
            if dashed {
                for w in corners.windows(2) {
                    let (a, b) = (w[0], w[1]);
                    let steps = ((b.0 - a.0).abs().max((b.1 - a.1).abs()) / 4).max(1);
                    for s in (0..steps).step_by(2) {
                        let p = |s: i32| (a.0 + (b.0 - a.0) * s / steps, a.1 + (b.1 - a.1) * s / steps);
                        line(vec![p(s), p(s + 1)], edge, 1).map_err(draw_err)?;
                    }
                }
            } else {
                line(corners.to_vec(), edge, 1).map_err(draw_err)?;
            }
        }
        Swatch::Line(c) => line(vec![(x0, mid), (x1, mid)], c, 2).map_err(draw_err)?,
        Swatch::Dashed(c) => {
            for k in 0..3 {
                let a = x0 + k * 8;
                line(vec![(a, mid), (a + 5, mid)], c, 2).map_err(draw_err)?;
            }
        }
        Swatch::Mark(c, m) => draw_marker(area, ((x0 + x1) / 2, mid), c, m)?,
        Swatch::Vertical(c) => {
            let x = (x0 + x1) / 2;
            line(vec![(x, mid - 7), (x, mid + 7)], c, 2).map_err(draw_err)?
        }
        Swatch::Heading => {}
    }
    Ok(())
}

/// Draws a legend in its own area (beside or below the data, so it never covers it).
pub fn draw_legend(area: &Area, entries: &[LegendEntry]) -> Result<(), String> {
    if entries.is_empty() {
        return Ok(());
    }
    let (w, _) = area.dim_in_pixel();
    let h = legend_height(entries) as i32;
    let box_w = (legend_width(entries) as i32 - 8).min(w as i32 - 4).max(20);
    area.draw(&Rectangle::new([(4, 4), (4 + box_w, h - 6)], RGBColor(150, 150, 150).stroke_width(1)))
        .map_err(draw_err)?;
    let plain = (FONT, LEGEND_PX).into_font().color(&BLACK);
    let italic = (FONT, LEGEND_PX).into_font().style(FontStyle::Italic).color(&BLACK);
    let note = (FONT, NOTE_PX).into_font().style(FontStyle::Italic).color(&NOTE_COLOUR);
    let mut y = 12i32;
    for e in entries {
        let mid = y + LEGEND_PX as i32 / 2;
        draw_swatch(area, e.swatch, (12, 34), mid)?;
        let style = if e.swatch == Swatch::Heading { &italic } else { &plain };
        let left = text_left(e) as i32;
        area.draw_text(&e.label, style, (left, y)).map_err(draw_err)?;
        for (k, n) in e.note_lines().enumerate() {
            let at = y + LEGEND_ROW as i32 - 2 + k as i32 * NOTE_ROW as i32;
            area.draw_text(n, &note, (left, at)).map_err(draw_err)?;
        }
        y += e.height() as i32;
    }
    Ok(())
}

/// Splits `area` into the data part and the legend part: a column on the right, or a band below
/// when the column would take more than 35% of the width.
pub fn split_for_legend<'a>(area: &Area<'a>, entries: &[LegendEntry]) -> (Area<'a>, Area<'a>) {
    let (w, h) = area.dim_in_pixel();
    let lw = legend_width(entries);
    if entries.is_empty() {
        let (a, b) = area.split_horizontally(w);
        return (a, b);
    }
    if (lw as f64) <= 0.35 * w as f64 {
        area.split_horizontally(w - lw)
    } else {
        let lh = legend_height(entries).min(h / 2);
        area.split_vertically(h - lh)
    }
}
