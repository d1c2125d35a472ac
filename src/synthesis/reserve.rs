//! The control reserve: the refinements are solved as if each control had a fraction `RESERVE` less
//! of its range, while the filter keeps the whole range.
//!
//! A value function computed by the level-set solver satisfies `max_u grad B · (f + g u) >= 0` at
//! its zero level only up to the scheme's error, and a filter that holds a control for a sampling
//! period departs from the continuous law between samples. Solving with the box shrunk by
//! `RESERVE` about its centre and filtering with the full box leaves, at every state of the
//! computed set, an authority of `RESERVE * sum_j |grad B · g_j| (u_max_j - u_min_j) / 2` that the
//! certificate did not count on: the slack that absorbs both errors, so that the filter's QP stays
//! feasible on the certified set and after a sample's drift just outside it. The price is a
//! certified set a little smaller than the kernel of the full box (what a brake that is 20% weaker
//! could still keep).
//!
//! Owns: the shrunk dynamics handed to the solver. It must not change `f` or `g`.

use crate::levelset::ControlAffine;
use crate::spec::Mode;

/// The fraction of each control's range kept back from the certificate.
pub const RESERVE: f64 = 0.2;

/// A mode's dynamics with its box shrunk by `fraction` about its centre.
pub struct Reserved<'a> {
    mode: &'a Mode,
    u_min: Vec<f64>,
    u_max: Vec<f64>,
}

impl<'a> Reserved<'a> {
    pub fn new(mode: &'a Mode, fraction: f64) -> Reserved<'a> {
        let keep = 1.0 - fraction.clamp(0.0, 1.0);
        let (mut u_min, mut u_max) = (Vec::new(), Vec::new());
        for (&lo, &hi) in mode.u_min.iter().zip(&mode.u_max) {
            let (c, r) = (0.5 * (lo + hi), 0.5 * (hi - lo));
            u_min.push(c - keep * r);
            u_max.push(c + keep * r);
        }
        Reserved { mode, u_min, u_max }
    }
}

impl ControlAffine for Reserved<'_> {
    fn n_states(&self) -> usize {
        self.mode.n_states()
    }
    fn n_controls(&self) -> usize {
        self.mode.n_controls()
    }
    fn eval(&self, x: &[f64], f: &mut [f64], g: &mut [f64]) {
        self.mode.eval(x, f, g)
    }
    fn u_min(&self) -> &[f64] {
        &self.u_min
    }
    fn u_max(&self) -> &[f64] {
        &self.u_max
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::spec::Automaton;

    #[test]
    fn the_box_shrinks_about_its_centre_and_nothing_else_changes() {
        let aut = Automaton::from_json(crate::examples::DUBINS.as_bytes()).unwrap();
        let m = &aut.modes[0];
        let r = Reserved::new(m, 0.25);
        for j in 0..m.n_controls() {
            let (c, h) = (0.5 * (m.u_min[j] + m.u_max[j]), 0.5 * (m.u_max[j] - m.u_min[j]));
            assert!((r.u_min()[j] - (c - 0.75 * h)).abs() < 1e-12 && (r.u_max()[j] - (c + 0.75 * h)).abs() < 1e-12);
        }
        let x = [1.0, 2.0, 0.3, 1.5];
        let (mut f1, mut g1, mut f2, mut g2) = (vec![0.0; 4], vec![0.0; 8], vec![0.0; 4], vec![0.0; 8]);
        m.eval(&x, &mut f1, &mut g1);
        r.eval(&x, &mut f2, &mut g2);
        assert_eq!((f1, g1), (f2, g2));
        assert_eq!(Reserved::new(m, 0.0).u_max(), &m.u_max[..]);
    }
}
