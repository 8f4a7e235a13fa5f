//! `umbrella bridge …`: the online loop live against a robot bus.

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context, Result, anyhow, bail};
use clap::{Parser, Subcommand};
use lcm_bridge::types::umbrella::RunInfo;
use lcm_bridge::{BodyMap, Clock, LcmLink, LinkConfig};
use planner::online::PlanningFailure;

use crate::SearchArgs;
use crate::loop_cmd::{
    REPLAY_BAR, RUN_BAR, bridge_message, loop_progress_bar, notice, per_robot_steps, print_outcome,
    print_task, replay_message, run_recorded, write_summary,
};

/// The buses the planner can sit on.
#[derive(Subcommand)]
pub enum BridgeCmd {
    /// LCM: mocap frames in (Drake's optitrack_frame_t or umbrella.body_pose_t), per-robot
    /// dispatches out, the task API (submit/cancel/query) and planner status on the bus.
    Lcm(LcmArgs),
    /// ROS 1: a native node (no ROS installation needed): mocap PoseStamped/Odometry in, per-robot
    /// move_base_simple/goal and umbrella_msgs/Dispatch out, the task API as services
    /// (~submit_task, ~cancel_task, ~list_tasks), latched plan/events/markers, /diagnostics.
    Ros1(crate::ros1_cmd::Ros1Args),
}

/// `umbrella bridge lcm`.
#[derive(clap::Args)]
pub struct LcmArgs {
    #[command(flatten)]
    pub(crate) search: SearchArgs,
    /// LCM URL, e.g. udpm://239.255.76.67:7667?ttl=0 (default: $LCM_DEFAULT_URL, else that).
    #[arg(long, default_value = "")]
    url: String,
    /// Body map (TOML: [[body]] id/name → robot/target). Default: robots are bodies 1..N in
    /// scene order, then the moving targets; each body is also named after its robot/target.
    #[arg(long)]
    map: Option<PathBuf>,
    /// Time base: `wall` steps the loop at the scene's dt in real time; `mocap` steps it by
    /// the mocap messages' utime (a simulator can then run faster than real time, lock-stepped
    /// on the planner_status_t sent after every step).
    #[arg(long, default_value = "wall", value_parser = ["wall", "mocap"])]
    clock: String,
    /// Seconds without a pose before a body is stale (reported; its robot is held).
    #[arg(long, default_value_t = 1.0)]
    stale_after: f64,
    /// Re-send every robot's dispatch at least this often, seconds.
    #[arg(long, default_value_t = 1.0)]
    dispatch_period: f64,
    /// planner_status_t period with the wall clock, seconds (mocap clock: every step).
    #[arg(long, default_value_t = 1.0)]
    status_period: f64,
    /// Mocap clock: give up when no mocap message arrives for this many seconds.
    #[arg(long, default_value_t = 30.0)]
    idle_timeout: f64,
    /// Stop the mission after this mission time, seconds.
    #[arg(long, default_value_t = 1000.0)]
    pub(crate) max_time: f64,
    /// Stay up after every task is done, waiting for new tasks, until --max-time or Ctrl-C
    /// (default: end when the mission is done).
    #[arg(long)]
    pub(crate) keep_running: bool,
    /// Output directory for the recording (run.mcap), plots and summary.
    #[arg(long, default_value = "out")]
    out: PathBuf,
}

/// Runs a `bridge` subcommand.
pub fn run(cmd: BridgeCmd) -> Result<()> {
    match cmd {
        BridgeCmd::Lcm(args) => lcm(args),
        BridgeCmd::Ros1(args) => crate::ros1_cmd::run(args),
    }
}

fn link_config(args: &LcmArgs, backend: String) -> Result<LinkConfig> {
    if !(args.max_time > 0.0) {
        bail!("--max-time must be positive");
    }
    if !(args.idle_timeout > 0.0 && args.idle_timeout.is_finite()) {
        bail!("--idle-timeout must be a positive number of seconds");
    }
    let cfg = LinkConfig {
        clock: args.clock.parse::<Clock>().map_err(anyhow::Error::msg)?,
        stale_after: args.stale_after,
        dispatch_period: args.dispatch_period,
        status_period: args.status_period,
        idle_timeout: Duration::from_secs_f64(args.idle_timeout),
        backend,
    };
    // "stale_after must be …" → "--stale-after must be …"
    cfg.validate()
        .map_err(|e| anyhow!("--{}", e.to_string().replace('_', "-")))?;
    Ok(cfg)
}

fn lcm(args: LcmArgs) -> Result<()> {
    let mut scenario = crate::load_scene(&args.search.scene)?;
    let mut opts = crate::options(&mut scenario, &args.search)?;
    opts.max_time = args.max_time;
    opts.keep_running = args.keep_running;
    opts.on_planning_failure = PlanningFailure::Hold;
    let (map, map_toml) = match &args.map {
        Some(p) => {
            let text = std::fs::read_to_string(p)
                .with_context(|| format!("cannot read the map file {}", p.display()))?;
            let map = BodyMap::from_toml_str(&text, &p.display().to_string(), &scenario)?;
            (map, text)
        }
        None => (BodyMap::default_for(&scenario), String::new()),
    };
    let scene_toml = match planner::scene::builtin_source(&args.search.scene) {
        Some(text) => text.to_string(),
        None => std::fs::read_to_string(&args.search.scene)
            .with_context(|| format!("cannot re-read the scene file {}", args.search.scene))?,
    };
    let run_info = RunInfo {
        utime: 0,
        scene: scenario.name.clone(),
        scene_toml,
        map_toml,
        argv: serde_json::to_string(&std::env::args().skip(1).collect::<Vec<_>>())?,
    };
    let backend = crate::backend(&args.search.backend);
    let cfg = link_config(&args, backend.name())?;
    let clock = cfg.clock;
    let metadata = crate::replay_cmd::run_metadata(&args.search.scene, &scenario, &opts)?;
    let mut link = LcmLink::connect(&args.url, &scenario, map, cfg)
        .with_context(|| format!("cannot open LCM URL `{}`", args.url))?;
    link.set_run_info(run_info);
    let mut planner = crate::predict_cmd::online_planner(
        &scenario,
        backend.as_ref(),
        opts,
        args.search.predictor.as_deref(),
    )?;

    let bar = loop_progress_bar(args.search.json, RUN_BAR)?;
    // Notices go above the bar on a terminal, else (and with --json) to stderr.
    let say = {
        let bar = bar.clone();
        move |m: String| notice(&bar, &m)
    };
    let notices = say.clone();
    link.set_notifier(Box::new(move |m| notices(format!("note: {m}"))));
    say(format!(
        "bridge lcm: scene {}, {:?} clock, {} mapped bodies: {}",
        scenario.name,
        clock,
        link.map().bodies.len(),
        link.map()
            .bodies
            .iter()
            .map(|b| format!("{} → {}", b.describe(), b.label))
            .collect::<Vec<_>>()
            .join(", ")
    ));
    let (report, mut link, stats) = run_recorded(
        &mut planner,
        link,
        &args.out,
        &scenario,
        &metadata,
        &bar,
        bridge_message,
    )?;
    link.finish(&report)?;

    let (mut summary, gantt_path) =
        crate::report_cmd::write_outputs(&scenario, &report, &args.out, &stats)?;
    summary["tasks"] = serde_json::to_value(link.tasks())?;
    summary["link"] = serde_json::to_value(link.stats())?;
    // A long-running process reports how much memory it needed at most.
    summary["peak_rss_kib"] = serde_json::json!(crate::report_cmd::peak_rss_kib());
    write_summary(&args.out, &summary)?;
    print_outcome(args.search.json, &summary, &report, &gantt_path, || {
        println!(
            "Recording: {} ({} messages; open in Foxglove, replay with `umbrella replay`)",
            stats.path, stats.total
        );
        for t in link.tasks() {
            print_task(t.id, &t.name, &t.state, &t.message);
        }
    })?;
    Ok(())
}

/// `umbrella replay FILE.lcmlog`: rebuilds the bridge from the log's `umbrella.run_info_t` (scene,
/// body map, arguments), runs the online loop offline on the log's mocap frames and task
/// requests (mocap clock, CPU backend), writes the summary and Gantt chart to `out`, and fails
/// when a mocap-clock run's dispatches differ from the logged ones.
pub fn replay_lcmlog(file: &Path, out: &Path, json: bool) -> Result<()> {
    let info = lcm_bridge::replay::read_run_info(file)?.ok_or_else(|| {
        anyhow!(
            "{}: no {} message; replay needs a log recorded while `umbrella bridge lcm` ran",
            file.display(),
            lcm_bridge::channels::RUN_INFO
        )
    })?;
    let argv: Vec<String> = serde_json::from_str(&info.argv).with_context(|| {
        format!(
            "{}: the recorded arguments are not a JSON list of strings",
            file.display()
        )
    })?;
    let cli =
        crate::Cli::try_parse_from(std::iter::once("umbrella".to_string()).chain(argv.clone()))
            .map_err(|e| {
                anyhow!(
                    "{}: cannot rebuild the bridge from its recorded arguments {argv:?}: {}",
                    file.display(),
                    e.to_string().lines().next().unwrap_or("")
                )
            })?;
    let Some(crate::Command::Bridge {
        bus: BridgeCmd::Lcm(args),
    }) = cli.command
    else {
        bail!(
            "{}: the log was not made by `umbrella bridge lcm` (arguments {argv:?})",
            file.display()
        );
    };
    let origin = format!(
        "{} (scene `{}` recorded in the log)",
        file.display(),
        info.scene
    );
    let mut scenario = planner::scene::Scenario::from_toml_str(&info.scene_toml, &origin)?;
    let mut opts = crate::options(&mut scenario, &args.search)?;
    let duration = lcm_bridge::replay::log_duration(file)?;
    opts.max_time = args.max_time.min(duration);
    opts.keep_running = args.keep_running;
    opts.on_planning_failure = PlanningFailure::Hold;
    let map = if info.map_toml.is_empty() {
        BodyMap::default_for(&scenario)
    } else {
        BodyMap::from_toml_str(&info.map_toml, &origin, &scenario)?
    };
    let live_clock = args.clock.parse::<Clock>().map_err(anyhow::Error::msg)?;
    if live_clock == Clock::Wall {
        eprintln!(
            "note: the run used the wall clock; the replay steps on the frames' utime, so its \
             decisions may differ"
        );
    }
    if opts.mcts.max_iterations.is_none() {
        eprintln!(
            "note: the run had no iteration cap (--iterations 0): its searches stopped on wall \
             time, so the replay may take other decisions"
        );
    }
    if args.search.backend != "cpu" {
        eprintln!(
            "note: the run used --backend {}; the replay runs on the CPU backend",
            args.search.backend
        );
    }
    let backend = gpu_rollouts::CpuBackend;
    let cfg = link_config(&args, gpu_rollouts::Backend::name(&backend))?;
    let mut metadata =
        crate::replay_cmd::run_metadata_for(&info.scene_toml, &argv, &scenario, &opts)?;
    metadata.insert("replay_of".into(), file.display().to_string());
    let mut planner = crate::predict_cmd::online_planner(
        &scenario,
        &backend,
        opts,
        args.search.predictor.as_deref(),
    )?;
    let bar = loop_progress_bar(json, REPLAY_BAR)?;
    // Before opening the log, as ever: `out` exists even when the log cannot be read.
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let log_link = lcm_bridge::LogLink::open(file, &scenario, map, cfg)?;
    let (report, mut log_link, stats) = run_recorded(
        &mut planner,
        log_link,
        out,
        &scenario,
        &metadata,
        &bar,
        replay_message,
    )?;
    log_link.finish(&report)?;
    let check = log_link.compare();

    let (mut summary, gantt_path) =
        crate::report_cmd::write_outputs(&scenario, &report, out, &stats)?;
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
        bail!(
            "replay of {} diverged from the logged dispatches ({} logged)",
            file.display(),
            check.logged_dispatches
        );
    }
    Ok(())
}
