//! `umbrella replay FILE`: re-runs the online loop on a recording's observations (CPU backend,
//! the recorded seed and search options) and checks that it takes the recorded decisions.
//! Also the metadata `run` records so that a replay can rebuild the planner.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow, bail};
use clap::Parser;
use gpu_rollouts::CpuBackend;
use indicatif::{ProgressBar, ProgressStyle};
use planner::online::RunOptions;
use planner::record::{RecordingLink, ReplayLink, ReplayOutcome, meta};
use planner::scene::Scenario;

/// Arguments of `umbrella replay`.
#[derive(clap::Args)]
pub struct ReplayArgs {
    /// The recording (`run.mcap` of an earlier run).
    file: PathBuf,
    /// Output directory for the replay's own recording, plots and summary.
    #[arg(long, default_value = "out/replay")]
    out: PathBuf,
    /// Print the comparison as JSON.
    #[arg(long)]
    json: bool,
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
    let search = serde_json::json!({
        "params": scenario.params,
        "max_iterations": opts.mcts.max_iterations,
        "budget_s": opts.mcts.budget.as_secs_f64(),
        "zeta_filter": opts.mcts.zeta_filter,
        "weighted": opts.weighted,
        "max_time": opts.max_time,
    });
    Ok(BTreeMap::from([
        (meta::SCENE.to_string(), scenario.name.clone()),
        (meta::SCENE_TOML.to_string(), scene_toml),
        (meta::SEED.to_string(), scenario.params.seed.to_string()),
        (meta::SEARCH_SEED.to_string(), opts.mcts.seed.to_string()),
        (meta::ARGV.to_string(), serde_json::to_string(&argv)?),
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
    match ext.as_str() {
        "mcap" => replay_mcap(&args),
        "lcmlog" => crate::bridge_cmd::replay_lcmlog(&args.file, &args.out, args.json),
        other => bail!(
            "{}: unsupported recording format `{}` (replay reads .mcap and .lcmlog)",
            args.file.display(),
            if other.is_empty() {
                "(no extension)".to_string()
            } else {
                format!(".{other}")
            }
        ),
    }
}

fn same_file(a: &Path, b: &Path) -> bool {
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
    let Some(crate::Command::Run(run_args)) = cli.command else {
        bail!(
            "{}: the recording was not made by `umbrella run` (arguments {argv:?}); replay \
             rebuilds `run` recordings",
            args.file.display()
        );
    };
    let mut scenario = recording.scenario()?;
    let mut opts = crate::options(&mut scenario, &run_args.search)?;
    opts.weighted = crate::apply_priorities(&mut scenario, &run_args.priority)?;
    opts.max_time = run_args.max_time;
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
    if run_args.search.backend != "cpu" {
        eprintln!(
            "note: the run used --backend {}; the replay runs on the CPU backend",
            run_args.search.backend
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
        run_args.search.predictor.as_deref(),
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
