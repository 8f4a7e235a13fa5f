//! `umbrella replay FILE`: re-runs the online loop on a recording's observations (CPU backend,
//! the recorded seed and search options) and checks that it takes the recorded decisions.
//! Also the metadata `run` records so that a replay can rebuild the planner.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow, bail};
use clap::Parser;
use gpu_rollouts::CpuBackend;
use indicatif::{ProgressBar, ProgressStyle};
use planner::online::{PlanningFailure, RunOptions};
use planner::record::{RecordingLink, ReplayLink, ReplayOutcome, meta};
use planner::scene::Scenario;

/// Arguments of `umbrella replay`.
#[derive(clap::Args)]
pub struct ReplayArgs {
    /// The recording (`run.mcap` of an earlier run, an LCM log, or a ROS 1 `.bag`).
    pub(crate) file: PathBuf,
    /// Output directory for the replay's own recording, plots and summary.
    #[arg(long, default_value = "out/replay")]
    pub(crate) out: PathBuf,
    /// Print the comparison as JSON.
    #[arg(long)]
    pub(crate) json: bool,
    /// `.bag` only: the scene (needed when the bag has no UMBRELLA run info, e.g. from
    /// `rosbag record`; overrides the recorded scene otherwise).
    #[arg(long)]
    pub(crate) scene: Option<String>,
    /// `.bag` only: topic map, the map file of `bridge ros1 --map` ([[body]] robot/target,
    /// name/topic, type); default: robots and moving targets on /vrpn_client_node/<name>/pose.
    #[arg(long)]
    pub(crate) map: Option<PathBuf>,
    /// `.bag` only: iterations per search (overrides the recorded run's; default 200).
    #[arg(long)]
    pub(crate) iterations: Option<usize>,
    /// `.bag` only: seconds without a pose before a body is stale.
    #[arg(long, default_value_t = 1.0)]
    pub(crate) stale_after: f64,
}

/// The `umbrella.run` metadata of a run: seed, arguments, the scene text and the effective
/// search options.
pub fn run_metadata(
    scene_arg: &str,
    scenario: &Scenario,
    opts: &RunOptions,
) -> Result<BTreeMap<String, String>> {
    let scene_toml = match planner::scene::builtin_source(scene_arg) {
        Some(text) => text.to_string(),
        None => std::fs::read_to_string(scene_arg)
            .with_context(|| format!("cannot re-read the scene file {scene_arg}"))?,
    };
    let mut argv: Vec<String> = std::env::args().skip(1).collect();
    if argv.is_empty() {
        argv.push("run".into()); // `umbrella` alone is `umbrella run` with the defaults
    }
    run_metadata_for(&scene_toml, &argv, scenario, opts)
}

/// [`run_metadata`] from the scene's text and the arguments that rebuild the run.
pub fn run_metadata_for(
    scene_toml: &str,
    argv: &[String],
    scenario: &Scenario,
    opts: &RunOptions,
) -> Result<BTreeMap<String, String>> {
    let search = serde_json::json!({
        "params": scenario.params,
        "max_iterations": opts.mcts.max_iterations,
        "budget_s": opts.mcts.budget.as_secs_f64(),
        "zeta_filter": opts.mcts.zeta_filter,
        "weighted": opts.weighted,
        "adaptive_cp": opts.adaptive,
        "max_time": opts.max_time,
        "region_rule": format!("{:?}", opts.region_rule),
        "protocol": opts.protocol.name(),
        "execution": opts.execution.name(),
    });
    Ok(BTreeMap::from([
        (meta::SCENE.to_string(), scenario.name.clone()),
        (meta::SCENE_TOML.to_string(), scene_toml.to_string()),
        (meta::SEED.to_string(), scenario.params.seed.to_string()),
        (meta::SEARCH_SEED.to_string(), opts.mcts.seed.to_string()),
        (meta::ARGV.to_string(), serde_json::to_string(argv)?),
        (meta::SEARCH.to_string(), search.to_string()),
    ]))
}

/// Runs `umbrella replay`.
pub fn run(args: ReplayArgs) -> Result<()> {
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
        "bag" => crate::bag_cmd::replay_bag(&args),
        "mcap" => replay_mcap(&args),
        "lcmlog" => crate::bridge_cmd::replay_lcmlog(&args.file, &args.out, args.json),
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

pub(crate) fn same_file(a: &Path, b: &Path) -> bool {
    match (a.canonicalize(), b.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    }
}

fn replay_mcap(args: &ReplayArgs) -> Result<()> {
    let recording = planner::record::read(&args.file)?;
    let argv: Vec<String> =
        serde_json::from_str(recording.meta(meta::ARGV)?).with_context(|| {
            format!(
                "{}: the recorded `argv` is not a JSON list of strings",
                args.file.display()
            )
        })?;
    let cli =
        crate::Cli::try_parse_from(std::iter::once("umbrella".to_string()).chain(argv.clone()))
            .map_err(|e| {
                anyhow!(
                    "{}: cannot rebuild the run from its recorded arguments {argv:?}: {}",
                    args.file.display(),
                    e.to_string().lines().next().unwrap_or("")
                )
            })?;
    // The search options, priorities and time limit of the recorded run.
    // Bridges hold their robots on planning failures; `run` stops with the error.
    let (search, priority, max_time, on_failure, keep_running) = match cli.command {
        Some(crate::Command::Run(a)) => (
            a.search,
            a.priority,
            a.max_time,
            PlanningFailure::Stop,
            false,
        ),
        Some(crate::Command::Bridge {
            bus: crate::bridge_cmd::BridgeCmd::Lcm(a),
        }) => (
            a.search,
            Vec::new(),
            a.max_time,
            PlanningFailure::Hold,
            a.keep_running,
        ),
        Some(crate::Command::Bridge {
            bus: crate::bridge_cmd::BridgeCmd::Ros1(a),
        }) => (
            a.search,
            Vec::new(),
            a.max_time,
            PlanningFailure::Hold,
            a.keep_running,
        ),
        _ => bail!(
            "{}: the recording was not made by `umbrella run` or `umbrella bridge` (arguments \
             {argv:?}); replay rebuilds those recordings",
            args.file.display()
        ),
    };
    let mut scenario = recording.scenario()?;
    let mut opts = crate::options(&mut scenario, &search)?;
    opts.weighted = crate::apply_priorities(&mut scenario, &priority)?;
    opts.max_time = max_time;
    opts.on_planning_failure = on_failure;
    opts.keep_running = keep_running;
    let recorded_seed = recording.meta(meta::SEED)?;
    if recorded_seed != scenario.params.seed.to_string() {
        bail!(
            "{}: recorded seed {recorded_seed} but the rebuilt run has seed {}",
            args.file.display(),
            scenario.params.seed
        );
    }
    if opts.mcts.max_iterations.is_none() {
        eprintln!(
            "note: the recorded run had no iteration cap (--iterations 0): its searches stopped \
             on wall time, so the replay may take other decisions"
        );
    }
    if search.backend != "cpu" {
        eprintln!(
            "note: the run used --backend {}; the replay runs on the CPU backend",
            search.backend
        );
    }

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
    let (mut planner, predictor_note) = crate::predict_cmd::online_planner_noted(
        &scenario,
        &backend,
        opts,
        search.predictor.as_deref(),
    )?;
    let mut metadata = recording.metadata.clone();
    metadata.insert("replay_of".into(), args.file.display().to_string());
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
        crate::report_cmd::write_outputs(&scenario, report, &args.out, &stats)?;
    }
    print_outcome(args, &outcome)?;
    crate::predict_cmd::say(&predictor_note, args.json);
    if !outcome.identical() || report.is_none() {
        bail!(
            "replay of {} diverged from the recording: {} difference(s) (first at t = {} s)",
            args.file.display(),
            outcome.divergence_count.max(1),
            outcome.divergences.first().map_or(f64::NAN, |d| d.time)
        );
    }
    Ok(())
}

fn print_outcome(args: &ReplayArgs, outcome: &ReplayOutcome) -> Result<()> {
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
