//! The commands that read a synthesised automaton from the store: `hycbf export` (every grid as
//! .npy and the report), `hycbf filter` and `hycbf simulate` (answered exactly as the endpoints
//! answer), and `hycbf plot` (the figure `plot.svg` draws).
//!
//! Owns: their plumbing between files and the shared layer (`app`, `wire`, `figures`). It must
//! not answer differently from the HTTP routes: both go through the same functions.

use std::path::Path;

use super::{
    open_succeeded, print_json, read_file, write_output, CliError, MonteCarloArgs, PlotArgs, SimulateFigureArgs,
};
use crate::app::{self, stored_automaton, stored_grids};
use crate::figures::{self, FigureError, FigureQuery, Format};
use crate::filter::SafetyFilter;
use crate::store::StoreLocation;
use crate::synthesis::GridKey;
use crate::wire;

pub(super) async fn export(db: &StoreLocation, id: &str, dir: &Path) -> Result<(), CliError> {
    let store = open_succeeded(db, id).await?;
    let grids = store.grids(id).await?;
    let report = store.report(id).await?.ok_or_else(|| CliError::Failed(format!("automaton {id} has no report")))?;
    store.close().await;
    std::fs::create_dir_all(dir).map_err(|e| CliError::Failed(format!("cannot create {}: {e}", dir.display())))?;
    for g in &grids {
        let values = g.decode(id)?;
        let path = dir.join(format!("{}.npy", g.meta.key.file_stem()));
        values.write_npy(&path).map_err(|e| CliError::Failed(e.to_string()))?;
    }
    let report: serde_json::Value =
        serde_json::from_str(&report).map_err(|e| CliError::Failed(format!("the stored report is unreadable: {e}")))?;
    let text = serde_json::to_string_pretty(&report).map_err(|e| CliError::Failed(e.to_string()))?;
    let path = dir.join("report.json");
    std::fs::write(&path, text + "\n")
        .map_err(|e| CliError::Failed(format!("cannot write {}: {e}", path.display())))?;
    println!("wrote {} grids and report.json to {}", grids.len(), dir.display());
    Ok(())
}

/// The safety filter of automaton `id`, whose synthesis must have succeeded.
async fn load_filter(db: &StoreLocation, id: &str) -> Result<SafetyFilter, CliError> {
    let store = open_succeeded(db, id).await?;
    let filter = app::load_filter(&store, id).await;
    store.close().await;
    Ok(filter?)
}

pub(super) async fn filter(db: &StoreLocation, id: &str, request: &Path) -> Result<(), CliError> {
    let text = read_file(request)?;
    let value: serde_json::Value = wire::parse_json(&text)?;
    let filter = load_filter(db, id).await?;
    if value.get("queries").is_some() {
        let batch: wire::BatchRequest = wire::parse_json(&text)?;
        print_json(&wire::filter_batch(&filter, &batch, usize::MAX)?)
    } else {
        let req: wire::FilterRequest = wire::parse_json(&text)?;
        let mut out = crate::filter::FilterOutput::with_controls(filter.automaton().controls.len());
        print_json(&wire::filter_one(&filter, &req, &mut out, "")?)
    }
}

pub(super) async fn simulate(
    db: &StoreLocation,
    id: &str,
    request: &Path,
    args: SimulateFigureArgs,
) -> Result<(), CliError> {
    let q = FigureQuery {
        format: args.format,
        x: args.x,
        y: args.y,
        at: args.at,
        width: args.width,
        height: args.height,
        ..FigureQuery::default()
    };
    let format = q.format().map_err(figure_error)?;
    if format == Format::Json {
        q.check_json().map_err(figure_error)?;
    }
    let text = read_file(request)?;
    let _: serde_json::Value = wire::parse_json(&text)?;
    let req: wire::SimulateRequest = wire::parse_json(&text)?;
    let filter = load_filter(db, id).await?;
    if format == Format::Json && args.output.is_none() {
        return print_json(&wire::simulate(&filter, &req)?);
    }
    let plan = figures::resolve_simulation(filter.automaton(), &q).map_err(figure_error)?;
    let resp = wire::simulate(&filter, &req)?;
    let out = match format {
        Format::Json => serde_json::to_string_pretty(&resp).map_err(|e| CliError::Failed(e.to_string()))? + "\n",
        Format::Svg => {
            let aut = filter.automaton();
            let unfiltered = figures::unfiltered_baseline(&req).and_then(|r| wire::simulate(&filter, &r).ok());
            let keys = figures::simulation_grids(aut, &resp);
            let store = open_succeeded(db, id).await?;
            let values = stored_grids(&store, id, &keys).await;
            store.close().await;
            let values = values?;
            let grids: Vec<(GridKey, &[f32])> = keys.into_iter().zip(values.iter().map(Vec::as_slice)).collect();
            figures::simulation_figure(aut, &plan, &resp, unfiltered.as_ref(), &grids).map_err(figure_error)?
        }
    };
    write_output(args.output.as_deref(), &out)
}

/// A figure error as the command line reports it: the message, at the flag.
fn figure_error(e: FigureError) -> CliError {
    match e {
        FigureError::Query { param, message } => CliError::Input { message, path: Some(format!("--{param}")) },
        FigureError::Draw(m) => CliError::Failed(m),
    }
}

/// `hycbf plot`: the figure `GET /v1/automata/{id}/plot.svg` answers.
pub(super) async fn plot(db: &StoreLocation, args: PlotArgs) -> Result<(), CliError> {
    let id = args.id.as_str();
    let store = open_succeeded(db, id).await?;
    let result = async {
        let aut = stored_automaton(&store, id).await?;
        let q = FigureQuery {
            grids: args.grids,
            x: args.x,
            y: args.y,
            at: args.at,
            width: args.width,
            height: args.height,
            format: None,
        };
        let plan = figures::resolve_plot(&aut, &q).map_err(figure_error)?;
        let values = stored_grids(&store, id, &plan.grids).await?;
        let refs: Vec<&[f32]> = values.iter().map(Vec::as_slice).collect();
        figures::slice_figure(&aut, &plan, &refs).map_err(figure_error)
    }
    .await;
    store.close().await;
    write_output(args.output.as_deref(), &result?)
}

pub(super) async fn montecarlo(db: &StoreLocation, args: MonteCarloArgs) -> Result<(), CliError> {
    use crate::montecarlo::{draw_cases, run, McConfig};
    use crate::simulate::Controller;
    let controller = match args.controller.as_str() {
        "switch_aware" => Controller::SwitchAware,
        "switch_unaware" => Controller::SwitchUnaware,
        "global" => Controller::Global,
        other => {
            return Err(CliError::Input {
                message: format!("unknown controller `{other}`: choose switch_aware, switch_unaware or global"),
                path: Some("--controller".into()),
            })
        }
    };
    if !(args.dt.is_finite() && args.dt > 0.0 && args.t_end.is_finite() && args.t_end >= args.dt) {
        return Err(CliError::Input {
            message: format!("--dt ({}) and --t-end ({}) must be positive with t_end >= dt", args.dt, args.t_end),
            path: Some("--dt".into()),
        });
    }
    let filter = load_filter(db, &args.id).await?;
    let aut = filter.automaton();
    let mode = match &args.mode {
        None => 0,
        Some(name) => aut.mode_index(name).ok_or_else(|| CliError::Input {
            message: format!(
                "there is no mode named `{name}`; the modes are {}",
                aut.modes.iter().map(|m| format!("`{}`", m.name)).collect::<Vec<_>>().join(", ")
            ),
            path: Some("--mode".into()),
        })?,
    };
    if controller == Controller::Global && !filter.has_global() {
        return Err(CliError::Input {
            message: "this automaton has no global_cbf".into(),
            path: Some("--controller".into()),
        });
    }
    let cfg = McConfig { mode, samples: args.runs, seed: args.seed, dt: args.dt, t_end: args.t_end, stop: None };
    let cases = draw_cases(&filter, &cfg);
    let started = std::time::Instant::now();
    let stats = run(&filter, &cfg, &cases, controller);
    let doc = serde_json::json!({
        "automaton": args.id,
        "mode": aut.modes[mode].name,
        "controller": args.controller,
        "seed": args.seed,
        "dt": args.dt,
        "t_end": args.t_end,
        "drawn": cases.len(),
        "stats": stats,
        "chatter_share": stats.chatter_share(),
        "seconds": started.elapsed().as_secs_f64(),
    });
    print_json(&doc)
}
