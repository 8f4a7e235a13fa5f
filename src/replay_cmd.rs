//! `umbrella replay FILE`: re-runs the online loop on a recording's observations (CPU backend,
//! the recorded configuration) and checks that it takes the recorded decisions. Reads
//! `run.mcap` of any run or bridge, LCM logs of `bridge lcm`, and ROS 1 bags.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow, bail};
use gpu_rollouts::CpuBackend;
use indicatif::{ProgressBar, ProgressStyle};
use lcm_bridge::{BodyMap, BridgeLink, Clock};
use planner::online::PlanningFailure;
use planner::record::{RecordingLink, ReplayLink, ReplayOutcome, meta};
use planner::scene::Scenario;
use ros1_bridge::BagLink;
use ros1_bridge::bag::{BagLinkConfig, BagReplayCheck, read_dispatch_steps, read_run_info};

use crate::options::recorded::{RecordedCommand, RunConfig};
use crate::options::{self, SearchArgs, same_file};
use crate::session;
use crate::session::outputs::{per_robot_steps, print_outcome, write_outputs, write_summary};
use crate::session::recorded_loop::{
    REPLAY_BAR, RecordTo, finish_recording, loop_progress_bar, recording_link, replay_message,
    run_recorded,
};

/// Arguments of `umbrella replay`.
#[derive(clap::Args)]
pub(crate) struct ReplayArgs {
    /// The recording (`run.mcap` of an earlier run, an LCM log, or a ROS 1 `.bag`).
    pub file: PathBuf,
    /// Output directory for the replay's own recording, plots and summary.
    #[arg(long, default_value = "out/replay")]
    pub out: PathBuf,
    /// Print the comparison as JSON.
    #[arg(long)]
    pub json: bool,
    /// `.bag` only: the scene (needed when the bag has no UMBRELLA run info, e.g. from
    /// `rosbag record`; overrides the recorded scene otherwise).
    #[arg(long)]
    pub scene: Option<String>,
    /// `.bag` only: topic map, the map file of `bridge ros1 --map` ([[body]] robot/target,
    /// name/topic, type); default: robots and moving targets on /vrpn_client_node/<name>/pose.
    #[arg(long)]
    pub map: Option<PathBuf>,
    /// `.bag` only: iterations per search (overrides the recorded run's; default 200).
    #[arg(long)]
    pub iterations: Option<usize>,
    /// `.bag` only: seconds without a pose before a body is stale.
    #[arg(long, default_value_t = 1.0)]
    pub stale_after: f64,
}

/// Runs `umbrella replay`.
pub(crate) fn run(args: ReplayArgs) -> Result<()> {
    let ext = args
        .file
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    if ext != "bag" && (args.scene.is_some() || args.map.is_some() || args.iterations.is_some()) {
        bail!("--scene, --map and --iterations apply to .bag replays only");
    }
    match ext.as_str() {
        "bag" => replay_bag(&args),
        "mcap" => replay_mcap(&args),
        "lcmlog" => replay_lcmlog(&args.file, &args.out, args.json),
        other => bail!(
            "{}: unsupported recording format `{}` (replay reads .mcap, .lcmlog and .bag)",
            args.file.display(),
            if other.is_empty() {
                "(no extension)".to_string()
            } else {
                format!(".{other}")
            }
        ),
    }
}

/// The configuration a recording was made with: its recorded [`RunConfig`] (`config`), or
/// for a version-1 recording, one rebuilt from its arguments (`argv`, a JSON list).
fn recorded_config(
    config: Option<&str>,
    argv: Option<&str>,
    scenario: &Scenario,
    origin: &Path,
) -> Result<RunConfig> {
    let name = origin.display().to_string();
    if let Some(text) = config.filter(|c| !c.is_empty()) {
        return RunConfig::from_json(text, &name);
    }
    let Some(argv) = argv else {
        bail!("{name}: the recording holds neither a run configuration nor its arguments");
    };
    let argv: Vec<String> = serde_json::from_str(argv)
        .with_context(|| format!("{name}: the recorded `argv` is not a JSON list of strings"))?;
    RunConfig::from_v1_argv(&argv, scenario)
        .with_context(|| format!("{name}: cannot rebuild the run from its recorded arguments"))
}

/// Notes why a replay may take other decisions than the run it replays.
fn note_differences(config: &RunConfig) {
    if config.options.mcts.max_iterations.is_none() {
        eprintln!(
            "note: the recorded run had no iteration cap (--iterations 0): its searches stopped \
             on wall time, so the replay may take other decisions"
        );
    }
    if config.backend != "cpu" {
        eprintln!(
            "note: the run used --backend {}; the replay runs on the CPU backend",
            config.backend
        );
    }
}

fn replay_mcap(args: &ReplayArgs) -> Result<()> {
    let recording = planner::record::read(&args.file)?;
    let mut scenario = recording.scenario()?;
    let config = recorded_config(
        recording.metadata.get(meta::CONFIG).map(String::as_str),
        recording.metadata.get(meta::ARGV).map(String::as_str),
        &scenario,
        &args.file,
    )?;
    let opts = config.apply(&mut scenario)?;
    let recorded_seed = recording.meta(meta::SEED)?;
    if recorded_seed != scenario.params.seed.to_string() {
        bail!(
            "{}: recorded seed {recorded_seed} but the rebuilt run has seed {}",
            args.file.display(),
            scenario.params.seed
        );
    }
    note_differences(&config);

    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    let out_file = args.out.join("run.mcap");
    if same_file(&out_file, &args.file) {
        bail!(
            "--out {}: the replay would overwrite the recording it reads; choose another directory",
            args.out.display()
        );
    }
    let backend = CpuBackend;
    let (mut planner, predictor_note) = session::online_planner(
        &scenario,
        &backend,
        opts,
        config.predictor.as_deref(),
        config.weights.as_deref(),
    )?;
    let mut metadata = recording.metadata.clone();
    metadata.insert("replay_of".into(), args.file.display().to_string());
    metadata.insert(meta::CONFIG.into(), config.to_json());
    let replay = ReplayLink::new(&recording);
    let mut link = RecordingLink::create(replay, &out_file, &scenario, &metadata)?;

    let bar = if args.json {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(recording.observations.len() as u64)
    };
    bar.set_style(
        ProgressStyle::with_template("{spinner} replay t = {msg} [{bar:30}] {pos}/{len} steps")
            .map_err(|e| anyhow!("{e}"))?,
    );
    let result = planner.run(&mut link, &mut |p| {
        bar.inc(1);
        bar.set_message(format!("{:5.0} s", p.time));
    });
    bar.finish_and_clear();
    let (report, finished) = match result {
        Ok(report) => {
            let finished = link.finish(Some(&report))?;
            (Some(report), finished)
        }
        Err(e) => {
            eprintln!("note: the replayed run stopped with an error: {e}");
            (None, link.finish(None)?)
        }
    };
    let (replay, stats) = finished;
    let outcome = replay.finish();
    if let Some(report) = &report {
        write_outputs(&scenario, report, &args.out, &stats)?;
    }
    print_comparison(args, &outcome)?;
    session::say(&predictor_note, args.json);
    if !outcome.identical() || report.is_none() {
        return Err(session::exit::RunFailed(format!(
            "replay of {} diverged from the recording: {} difference(s) (first at t = {} s)",
            args.file.display(),
            outcome.divergence_count.max(1),
            outcome.divergences.first().map_or(f64::NAN, |d| d.time)
        ))
        .into());
    }
    Ok(())
}

/// `umbrella replay FILE.bag`: see [`ReplayArgs`].
fn replay_bag(args: &ReplayArgs) -> Result<()> {
    let file = &args.file;
    let info = read_run_info(file)?;
    let field = |key: &str| info.as_ref().and_then(|i| i.get(key)).cloned();
    let recorded_scene_toml = field(meta::SCENE_TOML).and_then(|v| v.as_str().map(str::to_string));
    let (mut scenario, scene_toml) = match (&args.scene, &recorded_scene_toml) {
        (Some(scene), _) => (options::load_scene(scene)?, options::scene_source(scene)?),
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
    let recorded_argv: Option<Vec<String>> =
        field(meta::ARGV).and_then(|a| serde_json::from_value(a).ok());
    // The recorded run's configuration (a bag of `umbrella run --bag`), else `run`'s defaults
    // for the scene (a bag from `rosbag record`, or --scene given).
    let recorded = match (&args.scene, info.is_some()) {
        (None, true) => {
            let config = field(meta::CONFIG).map(|c| c.to_string());
            let argv = recorded_argv
                .as_ref()
                .map(|a| serde_json::json!(a).to_string());
            Some(recorded_config(
                config.as_deref(),
                argv.as_deref(),
                &scenario,
                file,
            )?)
        }
        _ => None,
    };
    let from_run = recorded
        .as_ref()
        .is_some_and(|c| matches!(c.command, RecordedCommand::Run { .. }));
    let mut config = match recorded.filter(|_| from_run) {
        Some(config) => config,
        None => {
            let search = SearchArgs::defaults(&scenario.name);
            let mut opts = search.resolve(&mut scenario)?;
            opts.max_time = 1000.0;
            RunConfig::new(
                RecordedCommand::Run {
                    failures: Vec::new(),
                },
                &scenario,
                &search,
                Vec::new(),
                &opts,
            )
        }
    };
    if let Some(n) = args.iterations {
        config.options.mcts.max_iterations = (n > 0).then_some(n);
    }
    // Bag input is recorded lab data: hold on planning failures as the live bridge does.
    config.options.on_planning_failure = PlanningFailure::Hold;
    let mut opts = config.apply(&mut scenario)?;
    let failures = config.failures(&scenario)?;
    let map = options::topic_map(args.map.as_deref(), &scenario)?;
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
    opts.max_time = opts.max_time.min(bag_link.duration());
    config.options.max_time = opts.max_time;
    if from_run {
        note_differences(&config);
    }
    let argv = recorded_argv.clone().unwrap_or_else(|| {
        vec![
            "run".into(),
            "--scene".into(),
            args.scene.clone().unwrap_or_default(),
        ]
    });
    let mut metadata = session::run_metadata(&scene_toml, &argv, &scenario, &config)?;
    metadata.insert("replay_of".into(), file.display().to_string());

    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    let out_bag = args.out.join("run.bag");
    if same_file(&out_bag, file) {
        bail!(
            "--out {}: the replay would overwrite the bag it reads; choose another directory",
            args.out.display()
        );
    }
    let backend = gpu_rollouts::CpuBackend;
    let (mut planner, predictor_note) = session::online_planner(
        &scenario,
        &backend,
        opts,
        config.predictor.as_deref(),
        config.weights.as_deref(),
    )?;
    let samples = bag_link.sample_count();
    let duration = bag_link.duration();
    let bag_link = recording_link(bag_link, Some(&out_bag), &scenario, &metadata)?;
    let bar = loop_progress_bar(args.json, REPLAY_BAR)?;
    let (report, bag_link, stats) = run_recorded(
        &mut planner,
        bag_link,
        &scenario,
        RecordTo {
            dir: &args.out,
            metadata: &metadata,
            foxglove: None,
        },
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

    let (mut summary, gantt_path) = write_outputs(&scenario, &report, &args.out, &stats)?;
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
    session::say(&predictor_note, args.json);
    if from_run && recorded_count > 0 && args.iterations.is_none() && !check.identical() {
        return Err(session::exit::RunFailed(format!(
            "replay of {} diverged from the recorded dispatches ({} recorded)",
            file.display(),
            recorded_count
        ))
        .into());
    }
    Ok(())
}

const RUN_INFO: &str = ros1_bridge::bag::RUN_INFO_TOPIC;

/// `umbrella replay FILE.lcmlog`: rebuilds the bridge from the log's `umbrella.run_info_t` (scene,
/// body map, arguments), runs the online loop offline on the log's mocap frames and task
/// requests (mocap clock, CPU backend), writes the summary and Gantt chart to `out`, and fails
/// when a mocap-clock run's dispatches differ from the logged ones.
fn replay_lcmlog(file: &Path, out: &Path, json: bool) -> Result<()> {
    let info = lcm_bridge::replay::read_run_info(file)?.ok_or_else(|| {
        anyhow!(
            "{}: no {} message; replay needs a log recorded while `umbrella bridge lcm` ran",
            file.display(),
            lcm_bridge::channels::RUN_INFO
        )
    })?;
    let origin = format!(
        "{} (scene `{}` recorded in the log)",
        file.display(),
        info.scene
    );
    let mut scenario = planner::scene::Scenario::from_toml_str(&info.scene_toml, &origin)?;
    let config = recorded_config(Some(&info.config), Some(&info.argv), &scenario, file)?;
    let RecordedCommand::BridgeLcm { lcm } = &config.command else {
        bail!(
            "{}: the log was not made by `umbrella bridge lcm` (arguments {})",
            file.display(),
            info.argv
        );
    };
    let mut opts = config.apply(&mut scenario)?;
    let duration = lcm_bridge::replay::log_duration(file)?;
    opts.max_time = opts.max_time.min(duration);
    let map = if info.map_toml.is_empty() {
        BodyMap::default_for(&scenario)
    } else {
        BodyMap::from_toml_str(&info.map_toml, &origin, &scenario)?
    };
    let live_clock = lcm.clock.parse::<Clock>().map_err(anyhow::Error::msg)?;
    if live_clock == Clock::Wall {
        eprintln!(
            "note: the run used the wall clock; the replay steps on the frames' utime, so its \
             decisions may differ"
        );
    }
    note_differences(&config);
    let backend = gpu_rollouts::CpuBackend;
    let cfg = lcm.link_config(gpu_rollouts::Backend::name(&backend))?;
    let argv: Vec<String> = serde_json::from_str(&info.argv).unwrap_or_default();
    let mut replayed = config.clone();
    replayed.options.max_time = opts.max_time;
    let mut metadata = session::run_metadata(&info.scene_toml, &argv, &scenario, &replayed)?;
    metadata.insert("replay_of".into(), file.display().to_string());
    let (mut planner, _) = session::online_planner(
        &scenario,
        &backend,
        opts,
        config.predictor.as_deref(),
        config.weights.as_deref(),
    )?;
    let bar = loop_progress_bar(json, REPLAY_BAR)?;
    // Before opening the log, as ever: `out` exists even when the log cannot be read.
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let log_link = lcm_bridge::LogLink::open(file, &scenario, map, cfg)?;
    let (report, mut log_link, stats) = run_recorded(
        &mut planner,
        log_link,
        &scenario,
        RecordTo {
            dir: out,
            metadata: &metadata,
            foxglove: None,
        },
        &bar,
        replay_message,
    )?;
    log_link.finish(&report)?;
    let check = log_link.compare();

    let (mut summary, gantt_path) = write_outputs(&scenario, &report, out, &stats)?;
    summary["replay_of"] = serde_json::json!(file.display().to_string());
    summary["replay_check"] = serde_json::to_value(&check)?;
    summary["identical"] = serde_json::json!(check.identical());
    write_summary(out, &summary)?;
    print_outcome(json, &summary, &report, &gantt_path, || {
        println!(
            "replay of {}: {} logged dispatches; per robot (logged/replayed steps): {}",
            file.display(),
            check.logged_dispatches,
            per_robot_steps(&check.robots)
        );
    })?;
    if live_clock == Clock::Mocap && !check.identical() {
        return Err(session::exit::RunFailed(format!(
            "replay of {} diverged from the logged dispatches ({} logged)",
            file.display(),
            check.logged_dispatches
        ))
        .into());
    }
    Ok(())
}

fn print_comparison(args: &ReplayArgs, outcome: &ReplayOutcome) -> Result<()> {
    if args.json {
        println!("{}", serde_json::to_string_pretty(outcome)?);
        return Ok(());
    }
    println!(
        "replay of {}: {} steps; compared {} events ({} replans), {} dispatches, {} forecasts: {}",
        args.file.display(),
        outcome.steps,
        outcome.events,
        outcome.replans,
        outcome.dispatches,
        outcome.forecasts,
        if outcome.identical() {
            "identical to the recording".to_string()
        } else {
            format!("{} DIFFERENCES", outcome.divergence_count)
        }
    );
    for d in &outcome.divergences {
        if d.fields.is_empty() {
            println!("  t = {} s, {}:", d.time, d.stream);
        } else {
            println!(
                "  t = {} s, {} differs in {}:",
                d.time,
                d.stream,
                d.fields.join(", ")
            );
        }
        println!("    recorded: {}", shorten(&d.recorded));
        println!("    replayed: {}", shorten(&d.replayed));
    }
    println!("replay recording: {}", args.out.join("run.mcap").display());
    Ok(())
}

fn shorten(s: &str) -> String {
    if s.chars().count() > 300 {
        format!("{}…", s.chars().take(300).collect::<String>())
    } else {
        s.to_string()
    }
}
