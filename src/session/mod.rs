//! What every command that plans shares once its options are resolved: building the planner
//! with its predictor, the metadata recorded with a run, the recorded loop with its progress
//! bar, Ctrl-C, and the outputs (plots, summary, report) a run leaves behind.

pub(crate) mod bridge;
pub(crate) mod exit;
pub(crate) mod interrupt;
pub(crate) mod live_view;
pub(crate) mod outputs;
pub(crate) mod parts;
pub(crate) mod predictor_cache;
pub(crate) mod recorded_loop;
pub(crate) mod ws_front;

use std::collections::BTreeMap;

use std::path::Path;

use anyhow::Result;
use gpu_rollouts::Backend;
use planner::online::{OnlinePlanner, RunOptions};
use planner::plan::InitialPlan;
use planner::predict::shipped::{PredictorChoice, select};
use planner::record::meta;
use planner::scene::Scenario;

use crate::options::recorded::RunConfig;

/// Fixes the leaf batch of `opts`'s search to the one it will use on `backend` (unless
/// `--leaf-batch` chose it), so that the recorded options make a replay, which runs on the
/// CPU, search alike.
pub(crate) fn pin_leaf_batch(opts: &mut RunOptions, backend: &dyn Backend) {
    opts.mcts
        .leaf_batch
        .get_or_insert(backend.preferred_leaf_batch());
}

/// Parses a `--predictor` name.
pub(crate) fn predictor_choice(name: &str) -> Result<PredictorChoice> {
    Ok(name.parse::<PredictorChoice>()?)
}

/// Says which predictor a successful `plan`/`run` used: on stdout after the text output, on
/// stderr with `--json` (stdout is the JSON document then).
pub(crate) fn say(note: &str, json: bool) {
    if json {
        eprintln!("{note}");
    } else {
        println!("{note}");
    }
}

/// The online planner with the chosen predictor (default: the LSTM, shipped or trained once
/// and cached for scenes without shipped weights; see [`predictor_cache`]) and a line saying
/// which predictor it uses (for [`say`]).
pub(crate) fn online_planner<'a>(
    scenario: &'a Scenario,
    backend: &'a dyn Backend,
    opts: RunOptions,
    predictor: Option<&str>,
    weights: Option<&Path>,
) -> Result<(OnlinePlanner<'a>, String)> {
    let choice = predictor.map(predictor_choice).transpose()?;
    let weights = match weights {
        Some(dir) => Some(dir.to_path_buf()),
        None => predictor_cache::weights_for(scenario, &predictor_cache::kinds_of(choice), false)?,
    };
    let sel = select(scenario, choice, weights.as_deref())?;
    let note = sel.description.clone();
    let planner = OnlinePlanner::with_selected(scenario, backend, sel, opts)?;
    Ok((planner, note))
}

/// The t = 0 plan of `umbrella plan` with the chosen predictor, and a line saying which.
pub(crate) fn initial_plan(
    scenario: &Scenario,
    backend: &dyn Backend,
    opts: &RunOptions,
    predictor: Option<&str>,
    weights: Option<&Path>,
) -> Result<(InitialPlan, String)> {
    let (mut planner, note) = online_planner(scenario, backend, opts.clone(), predictor, weights)?;
    Ok((planner.initial_plan()?, note))
}

/// The arguments this process was started with (after the program name), as recorded for
/// people; `umbrella` alone is `umbrella run` with the defaults.
pub(crate) fn argv() -> Vec<String> {
    let mut argv: Vec<String> = std::env::args().skip(1).collect();
    if argv.is_empty() {
        argv.push("run".into());
    }
    argv
}

/// The `umbrella.run` metadata of a run: the scene's text, seeds, the arguments (for people),
/// the effective search options (for people) and the resolved configuration (for replay).
pub(crate) fn run_metadata(
    scene_toml: &str,
    argv: &[String],
    scenario: &Scenario,
    config: &RunConfig,
) -> Result<BTreeMap<String, String>> {
    let opts = &config.options;
    let search = serde_json::json!({
        "params": scenario.params,
        "max_iterations": opts.mcts.max_iterations,
        "budget_s": opts.mcts.budget.as_secs_f64(),
        "zeta_filter": opts.mcts.zeta_filter,
        "transpositions": opts.mcts.transpositions,
        "polish": opts.mcts.polish,
        "weighted": opts.weighted,
        "adaptive_cp": opts.adaptive,
        "max_time": opts.max_time,
        "region_rule": format!("{:?}", opts.region_rule),
        "protocol": opts.protocol.name(),
        "execution": opts.execution.name(),
        "rollout": opts.rollout.name(),
    });
    Ok(BTreeMap::from([
        (meta::SCENE.to_string(), scenario.name.clone()),
        (meta::SCENE_TOML.to_string(), scene_toml.to_string()),
        (meta::SEED.to_string(), scenario.params.seed.to_string()),
        (meta::SEARCH_SEED.to_string(), opts.mcts.seed.to_string()),
        (meta::ARGV.to_string(), serde_json::to_string(argv)?),
        (meta::SEARCH.to_string(), search.to_string()),
        (meta::CONFIG.to_string(), config.to_json()),
    ]))
}
