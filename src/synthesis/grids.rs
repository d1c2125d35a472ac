//! The grids a synthesis computes and their names: `GridKind` (what a stored grid holds), `GridKey`
//! (a mode's or a transition's grid), the per-mode and per-transition grid sets and `Synthesis`.
//!
//! Owns: the names on the wire, in the store and in file names, and which kinds belong to modes and
//! which to transitions. It must not compute anything: `synthesize` fills these.

use serde::{Deserialize, Serialize};

use crate::grid::ValueGrid;
use crate::spec::Automaton;

use super::report::SynthesisReport;

/// The grids of one mode.
#[derive(Debug, Clone)]
pub struct ModeGrids {
    pub initial: Vec<f32>,
    pub local: Vec<f32>,
    pub safe: Vec<f32>,
}

impl ModeGrids {
    /// The values of a mode kind; `None` for a transition kind.
    pub fn get(&self, kind: GridKind) -> Option<&[f32]> {
        match kind {
            GridKind::Initial => Some(&self.initial),
            GridKind::Local => Some(&self.local),
            GridKind::Safe => Some(&self.safe),
            _ => None,
        }
    }
}

/// The grids of one transition.
#[derive(Debug, Clone)]
pub struct TransitionGrids {
    pub refined: Vec<f32>,
    pub safe_switching: Vec<f32>,
    pub unsafe_switching: Vec<f32>,
    pub back_unsafe: Vec<f32>,
}

impl TransitionGrids {
    /// The values of a transition kind; `None` for a mode kind.
    pub fn get(&self, kind: GridKind) -> Option<&[f32]> {
        match kind {
            GridKind::Refined => Some(&self.refined),
            GridKind::SafeSwitching => Some(&self.safe_switching),
            GridKind::UnsafeSwitching => Some(&self.unsafe_switching),
            GridKind::BackUnsafe => Some(&self.back_unsafe),
            _ => None,
        }
    }
}

/// Everything a synthesis computes.
#[derive(Debug, Clone)]
pub struct Synthesis {
    pub shape: Vec<usize>,
    pub modes: Vec<ModeGrids>,
    pub transitions: Vec<TransitionGrids>,
    /// The computed global CBF, when the spec asks for it (`global_cbf: {"refine": true}`).
    pub global: Option<Vec<f32>>,
    pub report: SynthesisReport,
}

impl Synthesis {
    /// Every grid with its name (`dry.initial`, `dry-ice.refined`, `global`), modes first, each
    /// in the order of `GridKind::MODE` and `GridKind::TRANSITION`, then the automaton's.
    pub fn named_grids<'a>(&'a self, aut: &'a Automaton) -> Vec<(GridKey, &'a [f32])> {
        let mut out = Vec::new();
        for (q, g) in self.modes.iter().enumerate() {
            for kind in GridKind::MODE {
                out.push((GridKey::mode(&aut.modes[q].name, kind), g.get(kind).unwrap_or_default()));
            }
        }
        for (k, g) in self.transitions.iter().enumerate() {
            let t = &aut.transitions[k];
            for kind in GridKind::TRANSITION {
                let key = GridKey::transition(&aut.modes[t.from].name, &aut.modes[t.to].name, kind);
                out.push((key, g.get(kind).unwrap_or_default()));
            }
        }
        if let Some(g) = &self.global {
            out.push((GridKey::automaton(GridKind::Global), g.as_slice()));
        }
        out
    }

    pub fn value_grid(&self, values: &[f32]) -> ValueGrid {
        ValueGrid::new(self.shape.clone(), values.to_vec())
    }
}

/// What a stored grid holds (docs/contract.md, "What a synthesis computes"): three kinds per mode,
/// four per transition, and the automaton's own (the computed global CBF). On the wire, in the
/// store and in file names each is its snake_case name (`safe_switching`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GridKind {
    /// `h_q` sampled on the grid: the mode's CBF as the spec gives it.
    Initial,
    /// The mode's local CBF: `h_q` refined against its `constraint` when `refine_cbf` is set, else `h_q`.
    Local,
    /// The mode's switch-aware CBF: the pointwise minimum of the refined CBFs of its outgoing
    /// transitions (its local CBF when it has none).
    Safe,
    /// `h_{q,q'}`: the local CBF refined by reachability so that its zero-superlevel set avoids the
    /// unsafe switching set.
    Refined,
    /// `min(g_G, h_q, h_q')`: the guard's states inside both `C_q` and `C_q'`.
    SafeSwitching,
    /// `min(g_G, h_q, -h_q')`: the unsafe switching set `U = (Guard ∩ C_q) \ C_q'`.
    UnsafeSwitching,
    /// `min(h_q, -h_{q,q'})`: the states of `C_q` the refinement took out (those that cannot avoid `U`).
    BackUnsafe,
    /// The computed global CBF: one CBF for every mode, whose zero-superlevel set is the largest
    /// set every mode can keep inside every mode's `constraint`. One per automaton.
    Global,
}

impl GridKind {
    /// The kinds kept for every mode, in storage order.
    pub const MODE: [GridKind; 3] = [GridKind::Initial, GridKind::Local, GridKind::Safe];
    /// The kinds kept for every transition, in storage order.
    pub const TRANSITION: [GridKind; 4] =
        [GridKind::Refined, GridKind::SafeSwitching, GridKind::UnsafeSwitching, GridKind::BackUnsafe];
    /// The kinds an automaton has once (not per mode or transition), when the synthesis computes them.
    pub const AUTOMATON: [GridKind; 1] = [GridKind::Global];

    /// The name on the wire, in the store and in file names.
    pub fn as_str(self) -> &'static str {
        match self {
            GridKind::Initial => "initial",
            GridKind::Local => "local",
            GridKind::Safe => "safe",
            GridKind::Refined => "refined",
            GridKind::SafeSwitching => "safe_switching",
            GridKind::UnsafeSwitching => "unsafe_switching",
            GridKind::BackUnsafe => "back_unsafe",
            GridKind::Global => "global",
        }
    }

    /// The kind named `name`, if there is one.
    pub fn parse(name: &str) -> Option<GridKind> {
        GridKind::MODE.into_iter().chain(GridKind::TRANSITION).chain(GridKind::AUTOMATON).find(|k| k.as_str() == name)
    }

    /// The mode kind named `name`: `None` for a transition kind or no kind at all.
    pub fn parse_mode(name: &str) -> Option<GridKind> {
        GridKind::parse(name).filter(|k| k.of_mode())
    }

    /// The transition kind named `name`: `None` for another kind or no kind at all.
    pub fn parse_transition(name: &str) -> Option<GridKind> {
        GridKind::parse(name).filter(|k| GridKind::TRANSITION.contains(k))
    }

    /// The automaton kind named `name` (`global`): `None` for another kind or no kind at all.
    pub fn parse_automaton(name: &str) -> Option<GridKind> {
        GridKind::parse(name).filter(|k| k.of_automaton())
    }

    /// True for the kinds a mode has, false for those of a transition or the automaton.
    pub fn of_mode(self) -> bool {
        GridKind::MODE.contains(&self)
    }

    /// True for the kinds the automaton has once.
    pub fn of_automaton(self) -> bool {
        GridKind::AUTOMATON.contains(&self)
    }

    /// The names of `kinds`, comma-separated (`initial, local, safe`), for messages.
    pub fn list(kinds: &[GridKind]) -> String {
        kinds.iter().map(|k| k.as_str()).collect::<Vec<_>>().join(", ")
    }
}

impl std::fmt::Display for GridKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for GridKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        GridKind::parse(s).ok_or_else(|| format!("unknown grid kind `{s}`"))
    }
}

/// The name of one stored grid: a mode's (`to` is `None`), a transition's, or the automaton's
/// (an automaton kind, with an empty `mode`: no mode is named so).
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct GridKey {
    pub mode: String,
    /// The target mode for transition grids.
    pub to: Option<String>,
    pub kind: GridKind,
}

impl GridKey {
    pub fn mode(mode: &str, kind: GridKind) -> GridKey {
        GridKey { mode: mode.into(), to: None, kind }
    }
    pub fn transition(from: &str, to: &str, kind: GridKind) -> GridKey {
        GridKey { mode: from.into(), to: Some(to.into()), kind }
    }
    /// The automaton's grid of an automaton kind (`GridKind::AUTOMATON`).
    pub fn automaton(kind: GridKind) -> GridKey {
        GridKey { mode: String::new(), to: None, kind }
    }
    /// The export file stem: `dry.initial`, `dry-ice.refined` or `global`.
    pub fn file_stem(&self) -> String {
        match &self.to {
            None if self.kind.of_automaton() => self.kind.to_string(),
            None => format!("{}.{}", self.mode, self.kind),
            Some(to) => format!("{}-{}.{}", self.mode, to, self.kind),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_kinds_read_back_from_their_names_and_belong_to_modes_or_transitions() {
        for kind in GridKind::MODE.into_iter().chain(GridKind::TRANSITION).chain(GridKind::AUTOMATON) {
            assert_eq!(GridKind::parse(kind.as_str()), Some(kind));
            assert_eq!(kind.to_string().parse::<GridKind>(), Ok(kind));
            assert_eq!(serde_json::to_value(kind).unwrap(), kind.as_str());
        }
        assert!(GridKind::MODE.iter().all(|k| k.of_mode()));
        assert!(GridKind::TRANSITION.iter().all(|k| !k.of_mode()));
        assert_eq!(GridKind::parse_mode("safe"), Some(GridKind::Safe));
        assert_eq!(GridKind::parse_mode("refined"), None);
        assert_eq!(GridKind::parse_transition("back_unsafe"), Some(GridKind::BackUnsafe));
        assert_eq!(GridKind::parse_transition("local"), None);
        assert_eq!(GridKind::parse_transition("global"), None);
        assert_eq!(GridKind::parse_mode("global"), None);
        assert_eq!(GridKind::parse_automaton("global"), Some(GridKind::Global));
        assert_eq!(GridKind::parse_automaton("safe"), None);
        assert!(GridKind::Global.of_automaton() && !GridKind::Global.of_mode());
        assert_eq!(GridKey::automaton(GridKind::Global).file_stem(), "global");
        assert_eq!(GridKind::parse("Safe"), None);
        assert_eq!(GridKind::list(&GridKind::MODE), "initial, local, safe");
        assert_eq!(GridKind::list(&GridKind::TRANSITION), "refined, safe_switching, unsafe_switching, back_unsafe");
        let key = GridKey::transition("dry", "ice", GridKind::UnsafeSwitching);
        assert_eq!(key.file_stem(), "dry-ice.unsafe_switching");
        assert_eq!(GridKey::mode("dry", GridKind::Initial).file_stem(), "dry.initial");
    }
}
