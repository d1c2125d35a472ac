//! The slice figure: several grids of an automaton cut through one plane, over its regions.
//!
//! Owns: composing `GET .../plot.svg` (and `hycbf plot`): the grids asked for as ticked
//! boundaries, the modes' regions and the violated constraint behind them, the cut chosen by
//! `slicing` and said in the subtitle, the legend. It must not read grids: the caller gives them.

use super::{backdrop, check_len, same_unit, slicing, state_label, FigureError, SlicePlan};
use crate::plot::{self, text_width, Layer, SliceView};
use crate::spec::Automaton;
use crate::synthesis::{GridKey, GridKind};

/// The modes a list of grids belongs to, in order (every mode when no grid names one).
pub(super) fn modes_of(aut: &Automaton, keys: &[GridKey]) -> Vec<usize> {
    let mut modes: Vec<usize> = Vec::new();
    for q in keys.iter().filter_map(|k| aut.mode_index(&k.mode)) {
        if !modes.contains(&q) {
            modes.push(q);
        }
    }
    if modes.is_empty() {
        modes = (0..aut.modes.len()).collect();
    }
    modes
}

/// The slice figure: `values[k]` are the values of `plan.grids[k]`.
pub fn slice_figure(aut: &Automaton, plan: &SlicePlan, values: &[&[f32]]) -> Result<String, FigureError> {
    if values.len() != plan.grids.len() {
        return Err(FigureError::Draw(format!("{} grids planned, {} given", plan.grids.len(), values.len())));
    }
    let names: Vec<String> = plan.grids.iter().map(GridKey::file_stem).collect();
    for (n, v) in names.iter().zip(values) {
        check_len(aut, n, v)?;
    }
    let grids: Vec<(GridKey, &[f32])> = plan.grids.iter().cloned().zip(values.iter().copied()).collect();
    let choice = slicing::plot_cut(aut, plan.x, plan.y, &plan.at, &grids);
    let layers: Vec<Layer> = names
        .iter()
        .zip(values)
        .zip(&plan.grids)
        .map(|((n, v), k)| Layer { label: n.clone(), values: v, hatched: k.kind == GridKind::UnsafeSwitching })
        .collect();
    let regions = backdrop::regions(aut, &modes_of(aut, &plan.grids), &choice);
    let plane = format!("{}–{} plane", aut.states[plan.x], aut.states[plan.y]);
    let fixed = choice.describe(aut);
    let subtitle =
        if fixed.is_empty() { format!("{plane}, the whole state space") } else { format!("{plane} at {fixed}") };
    let mut title = format!("{}: {}", aut.name, names.join(", "));
    if text_width(&title, 18) + 20 > plan.size.0 {
        title = format!("{}: {} grids", aut.name, names.len());
    }
    let view = SliceView {
        title: None,
        grid: &aut.grid,
        slice: &choice.slice,
        x_label: state_label(aut, plan.x),
        y_label: state_label(aut, plan.y),
        regions: &regions,
        layers: &layers,
        curves: &[],
        fit: false,
        same_scale: same_unit(aut, plan.x, plan.y),
    };
    plot::slice_svg(&title, &subtitle, &view, plan.size).map_err(FigureError::Draw)
}
