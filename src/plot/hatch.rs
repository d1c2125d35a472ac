//! Hatching: parallel strokes across the inside of a set.
//!
//! Owns: the strokes of a hatch in pixel coordinates (lines at one angle and spacing across a
//! frame, kept where the set's function is `>= 0`), so a set that matters most, such as where
//! switching is unsafe, reads at a glance without a fill that would blend with the others. It
//! must not know what the set is: the caller gives its function.

/// Hatch strokes across `frame` (`(left, top, right, bottom)` in pixels): lines at `angle`
/// degrees (counter-clockwise from the x axis as seen) every `spacing` pixels, each kept where
/// `value(x, y) >= 0`, to the pixel.
pub fn hatch_strokes(
    frame: (f64, f64, f64, f64),
    angle: f64,
    spacing: f64,
    value: &dyn Fn(f64, f64) -> Option<f64>,
) -> Vec<[(f64, f64); 2]> {
    let (left, top, right, bottom) = frame;
    let (sin, cos) = angle.to_radians().sin_cos();
    // Screen y grows downwards: the line's direction and its normal as seen.
    let d = (cos, -sin);
    let n = (sin, cos);
    let corners = [(left, top), (right, top), (left, bottom), (right, bottom)];
    let span = |v: (f64, f64)| {
        corners
            .iter()
            .map(|c| c.0 * v.0 + c.1 * v.1)
            .fold((f64::INFINITY, f64::NEG_INFINITY), |a, p| (a.0.min(p), a.1.max(p)))
    };
    let (c0, c1) = span(n);
    let (t0, t1) = span(d);
    let inside = |p: (f64, f64)| {
        p.0 >= left && p.0 <= right && p.1 >= top && p.1 <= bottom && value(p.0, p.1).is_some_and(|v| v >= 0.0)
    };
    let mut out = Vec::new();
    let mut c = c0 + spacing / 2.0;
    while c <= c1 {
        let at = |t: f64| (c * n.0 + t * d.0, c * n.1 + t * d.1);
        let mut run: Option<f64> = None;
        let mut t = t0;
        while t <= t1 + 1.0 {
            match (inside(at(t)), run) {
                (true, None) => run = Some(t),
                (false, Some(start)) => {
                    if t - 1.0 > start {
                        out.push([at(start), at(t - 1.0)]);
                    }
                    run = None;
                }
                _ => {}
            }
            t += 1.0;
        }
        c += spacing;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A disc hatched at 45 degrees: every stroke lies inside it (to a pixel), their ends on its
    /// edge, and together they cover it at the spacing asked.
    #[test]
    fn hatching_fills_a_disc_and_stays_inside() {
        let (cx, cy, r) = (100.0, 90.0, 40.0);
        let value = |x: f64, y: f64| Some(r - (x - cx).hypot(y - cy));
        let strokes = hatch_strokes((0.0, 0.0, 200.0, 180.0), 45.0, 6.0, &value);
        let expected = (2.0 * r / 6.0).round() as usize;
        assert!(strokes.len().abs_diff(expected) <= 1, "{} strokes, about {expected} expected", strokes.len());
        let mut length = 0.0;
        for [a, b] in &strokes {
            for p in [a, b] {
                let rho = (p.0 - cx).hypot(p.1 - cy);
                assert!(rho <= r && rho >= r - 1.5, "a stroke ends {rho} from the centre");
            }
            // Seen at 45 degrees: going right goes up the screen.
            assert!((b.0 - a.0) > 0.0 && (b.1 - a.1) < 0.0, "{a:?} -> {b:?}");
            length += (b.0 - a.0).hypot(b.1 - a.1);
        }
        let area = std::f64::consts::PI * r * r;
        assert!((length * 6.0 - area).abs() < 0.05 * area, "strokes of {length} px cover {} px²", length * 6.0);
        assert!(hatch_strokes((0.0, 0.0, 200.0, 180.0), 45.0, 6.0, &|_, _| Some(-1.0)).is_empty());
    }
}
