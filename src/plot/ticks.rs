//! Ticks that mark which side of a boundary is inside.
//!
//! Owns: placing short strokes at a regular spacing along a set's boundary (polylines in pixel
//! coordinates), each leaning into the set and clipped where the set ends, so a set reads as a
//! line with its inside marked and never as a fill that blends with another. It must not know
//! what the set is: the caller gives the boundary and a test of the inside.

/// How a boundary's ticks look, in pixels and degrees.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickStyle {
    /// The angle between the boundary and a tick, from 1 to 179 degrees (90: square to it).
    pub angle: f64,
    /// The distance between ticks along the boundary.
    pub spacing: f64,
    /// The longest tick.
    pub length: f64,
}

/// Each layer's tick angle in turn: neighbouring layers lean differently, so where two
/// boundaries run together their ticks stay apart.
const ANGLES: [f64; 8] = [90.0, 45.0, 135.0, 65.0, 115.0, 30.0, 150.0, 80.0];

impl TickStyle {
    /// The ticks of layer `k` of a slice.
    pub fn of_layer(k: usize) -> TickStyle {
        TickStyle { angle: ANGLES[k % ANGLES.len()], spacing: 7.0 + (k % 3) as f64, length: 7.0 }
    }
}

fn add(a: (f64, f64), b: (f64, f64), s: f64) -> (f64, f64) {
    (a.0 + s * b.0, a.1 + s * b.1)
}

/// Ticks along `lines` (polylines in pixels): one every `style.spacing` pixels of arc length, the
/// first half a spacing from a line's start, leaning `style.angle` from the boundary towards the
/// side where `value` is larger, and ending where `value` turns negative or after `style.length`.
/// `value(x, y)` is the set's function at a pixel (`>= 0` inside; `None` where it is unknown).
pub fn boundary_ticks(
    lines: &[Vec<(f64, f64)>],
    style: TickStyle,
    value: &dyn Fn(f64, f64) -> Option<f64>,
) -> Vec<[(f64, f64); 2]> {
    let (sin, cos) = style.angle.to_radians().sin_cos();
    let mut out = Vec::new();
    for line in lines {
        let mut next_at = style.spacing / 2.0;
        let mut walked = 0.0;
        for seg in line.windows(2) {
            let (a, b) = (seg[0], seg[1]);
            let len = (b.0 - a.0).hypot(b.1 - a.1);
            if len <= 1e-9 {
                continue;
            }
            let t = ((b.0 - a.0) / len, (b.1 - a.1) / len);
            while next_at <= walked + len {
                let p = add(a, t, next_at - walked);
                next_at += style.spacing;
                // The inside is the side of the normal where the set's value is larger.
                let n = (-t.1, t.0);
                let (ahead, behind) = (add(p, n, 2.0), add(p, n, -2.0));
                let (Some(plus), Some(minus)) = (value(ahead.0, ahead.1), value(behind.0, behind.1)) else {
                    continue;
                };
                let n_in = if plus >= minus { n } else { (-n.0, -n.1) };
                // Lean the same way relative to the inside on every line, whichever way it runs.
                let forward = if t.0 * n_in.1 - t.1 * n_in.0 >= 0.0 { t } else { (-t.0, -t.1) };
                let d = (cos * forward.0 + sin * n_in.0, cos * forward.1 + sin * n_in.1);
                let mut reach = 0.0;
                let mut s = 1.0;
                while s <= style.length {
                    let q = add(p, d, s);
                    match value(q.0, q.1) {
                        Some(v) if v >= 0.0 || s < 1.5 => reach = s,
                        _ => break,
                    }
                    s += 1.0;
                }
                if reach >= 2.0 {
                    out.push([p, add(p, d, reach)]);
                }
            }
            walked += len;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A disc of radius 50 px: ticks every 8 px around it, each starting on the circle and
    /// pointing inside, square to the boundary, their full length.
    #[test]
    fn ticks_start_on_the_boundary_and_point_inside() {
        let (cx, cy, r) = (100.0, 80.0, 50.0);
        let circle: Vec<(f64, f64)> = (0..=400)
            .map(|k| {
                let a = k as f64 / 400.0 * std::f64::consts::TAU;
                (cx + r * a.cos(), cy + r * a.sin())
            })
            .collect();
        let value = |x: f64, y: f64| Some(r - (x - cx).hypot(y - cy));
        let style = TickStyle { angle: 90.0, spacing: 8.0, length: 6.0 };
        let ticks = boundary_ticks(&[circle], style, &value);
        let expected = (std::f64::consts::TAU * r / 8.0).floor() as usize;
        assert!(ticks.len().abs_diff(expected) <= 1, "{} ticks, about {expected} expected", ticks.len());
        for [p, q] in &ticks {
            assert!(((p.0 - cx).hypot(p.1 - cy) - r).abs() < 0.1, "a tick starts off the circle: {p:?}");
            let inner = (q.0 - cx).hypot(q.1 - cy);
            assert!((inner - (r - 6.0)).abs() < 0.2, "a square tick of 6 px ends 6 px inside: {inner}");
        }
    }

    /// A thin band 3 px wide: the ticks stop where the band ends, on whichever side the line
    /// was walked from; slanted ticks lean into the band.
    #[test]
    fn ticks_are_clipped_to_the_set_and_lean_inside() {
        let value_band = |_x: f64, y: f64| Some(if (0.0..=3.0).contains(&y) { 1.0 } else { -1.0 });
        for line in [vec![(0.0, 0.0), (100.0, 0.0)], vec![(100.0, 0.0), (0.0, 0.0)]] {
            for angle in [90.0, 45.0] {
                let ticks = boundary_ticks(
                    std::slice::from_ref(&line),
                    TickStyle { angle, spacing: 10.0, length: 8.0 },
                    &value_band,
                );
                assert_eq!(ticks.len(), 10, "{angle}");
                for [p, q] in &ticks {
                    assert!(q.1 > p.1, "the tick goes into the band: {p:?} -> {q:?}");
                    assert!(q.1 <= 3.0 + 1e-9, "the tick stops at the band's far side: {q:?}");
                }
            }
        }
    }
}
