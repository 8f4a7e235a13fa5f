//! ROS 1 bags on the command line: `umbrella run --bag FILE.bag` (record the simulated run),
//! `umbrella replay FILE.bag` (mocap poses from a bag into the online loop) and
//! `umbrella predict train --from-bag FILE.bag` (predictor data sets from bag pose topics).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::Parser;
use planner::online::Link;
use planner::predict::eval::SIGMA_SPLIT;
use planner::predict::{CalibrationSpec, Layout, RegionRule, ScoreTable, TrainOptions};
use planner::record::meta;
use planner::scene::Scenario;
use ros1_bridge::bag::{
    BagLinkConfig, BagRecordOptions, BagReplayCheck, BagStats, ImportOptions, import_datasets,
    read_dispatch_steps, read_run_info,
};
use ros1_bridge::mapping::{Convention, TopicMap};
use ros1_bridge::{BagLink, BagRecorder, BagRecordingLink};

use crate::loop_cmd::{
    REPLAY_BAR, loop_progress_bar, per_robot_steps, print_outcome, replay_message, run_recorded,
    write_summary,
};

/// The run metadata (`run_metadata`'s map) as run-info JSON fields: `argv` and `search` as
/// JSON, the rest as strings.
fn info_fields(metadata: &BTreeMap<String, String>) -> Vec<(String, serde_json::Value)> {
    metadata
        .iter()
        .map(|(k, v)| {
            let value = if k == meta::ARGV || k == meta::SEARCH {
                serde_json::from_str(v).unwrap_or_else(|_| v.clone().into())
            } else {
                v.clone().into()
            };
            (k.clone(), value)
        })
        .collect()
}

/// `inner`, also recording into the bag at `bag` when given (`umbrella run --bag`).
pub fn recording_link<L: Link>(
    inner: L,
    bag: Option<&Path>,
    scenario: &Scenario,
    metadata: &BTreeMap<String, String>,
) -> Result<BagRecordingLink<L>> {
    let recorder = bag
        .map(|path| {
            if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
                std::fs::create_dir_all(dir)
                    .with_context(|| format!("cannot create {}", dir.display()))?;
            }
            let opts = BagRecordOptions {
                metadata: info_fields(metadata),
                ..BagRecordOptions::default()
            };
            BagRecorder::create(path, scenario, opts)
                .with_context(|| format!("cannot create the bag {}", path.display()))
        })
        .transpose()?;
    Ok(BagRecordingLink::maybe(inner, recorder))
}

/// Closes the bag of [`recording_link`], if any.
pub fn finish_recording<L: Link>(link: BagRecordingLink<L>) -> Result<Option<BagStats>> {
    Ok(link.finish()?.1)
}

fn read_map(map: Option<&Path>, scenario: &Scenario) -> Result<TopicMap> {
    Ok(match map {
        Some(p) => {
            let text = std::fs::read_to_string(p)
                .with_context(|| format!("cannot read the topic map {}", p.display()))?;
            TopicMap::from_toml_str(&text, &p.display().to_string(), scenario, Convention::Vrpn)?
        }
        None => TopicMap::default_for(scenario, Convention::Vrpn),
    })
}

/// `umbrella replay FILE.bag`: see [`crate::replay_cmd::ReplayArgs`].
pub fn replay_bag(args: &crate::replay_cmd::ReplayArgs) -> Result<()> {
    let file = &args.file;
    let info = read_run_info(file)?;
    let recorded_argv: Option<Vec<String>> = info
        .as_ref()
        .and_then(|i| i.get(meta::ARGV))
        .and_then(|a| serde_json::from_value(a.clone()).ok());
    // Rebuild `umbrella run`'s arguments: the recorded ones, else defaults for --scene.
    let recorded_run = recorded_argv.as_ref().and_then(|argv| {
        match crate::Cli::try_parse_from(
            std::iter::once("umbrella".to_string()).chain(argv.clone()),
        ) {
            Ok(crate::Cli {
                command: Some(crate::Command::Run(a)),
            }) => Some(a),
            _ => None,
        }
    });
    let recorded_scene_toml = info
        .as_ref()
        .and_then(|i| i.get(meta::SCENE_TOML))
        .and_then(|v| v.as_str())
        .map(str::to_string);
    let (mut scenario, scene_toml) = match (&args.scene, &recorded_scene_toml) {
        (Some(scene), _) => {
            let scenario = crate::load_scene(scene)?;
            let text = match planner::scene::builtin_source(scene) {
                Some(t) => t.to_string(),
                None => std::fs::read_to_string(scene)
                    .with_context(|| format!("cannot re-read the scene file {scene}"))?,
            };
            (scenario, text)
        }
        (None, Some(text)) => {
            let origin = format!("{} (scene recorded in {})", file.display(), RUN_INFO);
            (Scenario::from_toml_str(text, &origin)?, text.clone())
        }
        (None, None) => bail!(
            "{}: the bag has no UMBRELLA run info ({RUN_INFO}); pass --scene NAME (and --map FILE \
             when the poses are not on /vrpn_client_node/<name>/pose)",
            file.display()
        ),
    };
    // decisions are comparable when the run is rebuilt from `umbrella run`'s recorded arguments
    let from_run = recorded_run.is_some() && args.scene.is_none();
    let mut run = match recorded_run {
        Some(a) if args.scene.is_none() => a,
        _ => {
            let scene = args.scene.clone().unwrap_or_else(|| scenario.name.clone());
            match crate::Cli::try_parse_from(["umbrella", "run", "--scene", &scene]) {
                Ok(crate::Cli {
                    command: Some(crate::Command::Run(a)),
                }) => a,
                _ => bail!("cannot build the run options for scene {scene}"),
            }
        }
    };
    if let Some(n) = args.iterations {
        run.search.iterations = n;
    }
    let mut opts = crate::options(&mut scenario, &run.search)?;
    opts.weighted = crate::apply_priorities(&mut scenario, &run.priority)?;
    // Bag input is recorded lab data: hold on planning failures as the live bridge does.
    opts.on_planning_failure = planner::online::PlanningFailure::Hold;
    let failures = crate::parse_failures(&scenario, &run.fail)?;
    let map = read_map(args.map.as_deref(), &scenario)?;
    let cfg = BagLinkConfig {
        stale_after: args.stale_after,
        failures,
        origin_ns: None,
    };
    if !(cfg.stale_after > 0.0 && cfg.stale_after.is_finite()) {
        bail!("--stale-after must be a positive number of seconds");
    }
    let bag_link = BagLink::open(file, &scenario, &map, cfg)?;
    for n in bag_link.notes() {
        eprintln!("note: {n}");
    }
    opts.max_time = run.max_time.min(bag_link.duration());
    if run.search.backend != "cpu" {
        eprintln!(
            "note: the run used --backend {}; the replay runs on the CPU backend",
            run.search.backend
        );
    }
    if from_run && opts.mcts.max_iterations.is_none() {
        eprintln!(
            "note: the run had no iteration cap (--iterations 0): its searches stopped on wall \
             time, so the replay may take other decisions"
        );
    }
    let argv = recorded_argv.clone().unwrap_or_else(|| {
        vec![
            "run".into(),
            "--scene".into(),
            args.scene.clone().unwrap_or_default(),
        ]
    });
    let mut metadata = crate::replay_cmd::run_metadata_for(&scene_toml, &argv, &scenario, &opts)?;
    metadata.insert("replay_of".into(), file.display().to_string());

    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    let out_bag = args.out.join("run.bag");
    if crate::replay_cmd::same_file(&out_bag, file) {
        bail!(
            "--out {}: the replay would overwrite the bag it reads; choose another directory",
            args.out.display()
        );
    }
    let backend = gpu_rollouts::CpuBackend;
    let (mut planner, predictor_note) = crate::predict_cmd::online_planner_noted(
        &scenario,
        &backend,
        opts,
        run.search.predictor.as_deref(),
    )?;
    let samples = bag_link.sample_count();
    let duration = bag_link.duration();
    let bag_link = recording_link(bag_link, Some(&out_bag), &scenario, &metadata)?;
    let bar = loop_progress_bar(args.json, REPLAY_BAR)?;
    let (report, bag_link, stats) = run_recorded(
        &mut planner,
        bag_link,
        &args.out,
        &scenario,
        &metadata,
        &bar,
        replay_message,
    )?;
    let replayed = bag_link
        .recorder()
        .map(|r| r.dispatch_steps().to_vec())
        .unwrap_or_default();
    let out_stats = finish_recording(bag_link)?;
    let (recorded, recorded_count) = read_dispatch_steps(file)?;
    let names: Vec<String> = scenario.robots.iter().map(|r| r.name.clone()).collect();
    let check = BagReplayCheck::new(&names, &recorded, recorded_count, &replayed);

    let (mut summary, gantt_path) =
        crate::report_cmd::write_outputs(&scenario, &report, &args.out, &stats)?;
    summary["replay_of"] = serde_json::json!(file.display().to_string());
    summary["bag_input"] = serde_json::json!({
        "poses": samples,
        "duration_s": duration,
        "run_info": info.is_some(),
    });
    summary["bag"] = serde_json::to_value(&out_stats)?;
    summary["replay_check"] = serde_json::to_value(&check)?;
    summary["identical"] = serde_json::json!(check.identical());
    write_summary(&args.out, &summary)?;
    print_outcome(args.json, &summary, &report, &gantt_path, || {
        println!(
            "replay of {}: {samples} poses over {duration:.1} s; {}",
            file.display(),
            if check.recorded_dispatches == 0 {
                "no recorded dispatches to compare".to_string()
            } else {
                format!(
                    "{} recorded dispatches; per robot (recorded/replayed steps): {} → {}",
                    check.recorded_dispatches,
                    per_robot_steps(&check.robots),
                    if check.identical() {
                        "identical"
                    } else {
                        "DIFFERENT"
                    }
                )
            }
        );
        println!(
            "replay recording: {}, bag: {}",
            args.out.join("run.mcap").display(),
            out_bag.display()
        );
    })?;
    crate::predict_cmd::say(&predictor_note, args.json);
    if from_run && recorded_count > 0 && args.iterations.is_none() && !check.identical() {
        bail!(
            "replay of {} diverged from the recorded dispatches ({} recorded)",
            file.display(),
            recorded_count
        );
    }
    Ok(())
}

const RUN_INFO: &str = ros1_bridge::bag::RUN_INFO_TOPIC;

/// Options of `predict train --from-bag`.
pub struct FromBag {
    /// The bag.
    pub bag: PathBuf,
    /// Topic map file.
    pub topic_map: Option<PathBuf>,
    /// How poses become trajectories.
    pub import: ImportOptions,
}

/// `umbrella predict train --from-bag`: D_tra and D_cal of every moving target from the bag,
/// then training and normalised-region calibration as `predict train` does on generated data.
pub fn train_from_bag(
    scenario: &Scenario,
    opts: &TrainOptions,
    out: &Path,
    from: &FromBag,
) -> Result<()> {
    let map = read_map(from.topic_map.as_deref(), scenario)?;
    let data = import_datasets(&from.bag, scenario, &map, &from.import)?;
    let mut train_sets = vec![None; scenario.targets.len()];
    for d in &data {
        println!(
            "{} target {}: {} poses on {} over {:.1} s → D_tra {} and D_cal {} trajectories of \
             {} steps",
            from.bag.display(),
            d.train.target,
            d.poses,
            d.topic,
            d.span_s,
            d.train.trajectories.len(),
            d.calibration.trajectories.len(),
            d.train.trajectories[0].len()
        );
        train_sets[d.target] = Some(d.train.clone());
    }
    let (mut model, started, trained) =
        crate::predict_cmd::train_with_progress(scenario, opts, out, |stop, progress| {
            planner::predict::rnn::train_scene_on(scenario, opts, &train_sets, stop, progress)
        })?;
    let layout = Layout::for_scenario(scenario);
    let delta = scenario.params.delta;
    let spec = CalibrationSpec {
        times: layout.times.clone(),
        horizon: layout.horizon,
        block: layout.block,
    };
    let mut targets = Vec::new();
    let mut size = usize::MAX;
    for m in 0..scenario.targets.len() {
        let Some(d) = data.iter().find(|d| d.target == m) else {
            targets.push(planner::predict::Calibration::zero(
                RegionRule::Normalized,
                delta,
                layout.horizon,
                layout.times.clone(),
            ));
            continue;
        };
        let sigma = &d.train.trajectories[..d.train.trajectories.len().min(SIGMA_SPLIT)];
        let table = ScoreTable::fit(&model, m, &d.calibration.trajectories, sigma, &spec)?;
        let k = table.size();
        size = size.min(k);
        if ((k + 1) as f64 * (1.0 - delta)).ceil() as usize > k {
            eprintln!(
                "warning: target {}: K = {k} calibration trajectories are too few for δ = {delta}: \
                 its regions are unbounded (record longer or use a shorter --window)",
                d.train.target
            );
        }
        targets.push(table.calibration(RegionRule::Normalized, delta));
    }
    crate::predict_cmd::save_calibrated(
        &mut model,
        scenario,
        opts,
        out,
        (targets, size),
        (started, trained),
        &format!(" on {}", from.bag.display()),
    )
}
