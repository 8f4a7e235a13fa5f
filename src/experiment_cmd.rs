//! `umbrella compare`, `umbrella scale` and `umbrella convergence`: the paper's experiments.

use std::path::PathBuf;

use anyhow::{Result, anyhow, bail};
use clap::Args;
use gpu_rollouts::CpuBackend;
use indicatif::{ProgressBar, ProgressStyle};
use planner::baselines::Method;
use planner::experiments::{
    self, CompareOptions, MethodStats, MethodValues, Mode, ProtocolChoice, Shard, SkippedMethod,
};
use planner::predict::shipped::PredictorChoice;
use planner::scene::Scenario;

/// Options of `umbrella compare`.
#[derive(Args)]
pub(crate) struct CompareArgs {
    /// Scene name or TOML file.
    #[arg(long, default_value = "scene-1")]
    scene: String,
    /// Number of sampled worlds.
    #[arg(long, default_value_t = 500)]
    samples: usize,
    /// Methods (comma-separated): Ours, NU, NTP, MILP, BnB, Ours-G, Ours-P10, CS. A build
    /// without `--features milp` skips MILP (an error when it is the only method).
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "Ours,NU,NTP,MILP,BnB,Ours-G,Ours-P10,CS"
    )]
    methods: Vec<String>,
    /// Search budget per planning call, seconds.
    #[arg(long, default_value_t = 10.0)]
    budget: f64,
    /// Iterations per search (0 = time budget only).
    #[arg(long, default_value_t = 200)]
    iterations: usize,
    /// Plan once at t = 0 (`t0`) or run the online loop (`online`).
    #[arg(long, default_value = "t0", value_parser = ["t0", "online"])]
    mode: String,
    /// Base seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Sampled target trajectories per plan evaluation, z (overrides the scene's).
    #[arg(long)]
    z: Option<u32>,
    #[command(flatten)]
    planner: crate::options::PlannerArgs,
    #[command(flatten)]
    world: crate::options::WorldShiftArgs,
    /// Replanning protocol in online mode: `paper` (Ours and its variants run Alg. 2 with the
    /// degradation trigger; NTP, MILP and BnB replan only on events, as in the paper), `full`
    /// (Alg. 2 for all) or `event-only` (events only, for all).
    #[arg(long, default_value = "paper", value_parser = ["paper", "full", "event-only"])]
    protocol: String,
    /// Predictor of Ours, NU and Ours-P10 (default: lstm, shipped or trained once for the
    /// scene and cached; Ours-G's GRU likewise).
    #[arg(long, value_parser = ["lstm", "gru", "cv"])]
    predictor: Option<String>,
    /// Print JSON.
    #[arg(long)]
    json: bool,
    /// Run only part K of N of the sampled worlds (the worlds i with i mod N = K - 1) and
    /// write the part to `--partial`; `umbrella merge` combines the N parts into the result
    /// of the whole comparison.
    #[arg(long, requires = "partial")]
    shard: Option<Shard>,
    /// Where a `--shard` run writes its part (JSON).
    #[arg(long, requires = "shard")]
    partial: Option<PathBuf>,
}

/// What a comparison's output says besides its rows.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
struct CompareHeader {
    scene: String,
    mode: String,
    samples: usize,
    protocol: String,
    region_rule: String,
    execution: String,
    /// How Eval's sampled worlds deviate from the forecast (`residual` or `disc`).
    #[serde(default)]
    sampling: String,
    /// What the makespan averages over (`subtasks` or `tasks`).
    #[serde(default)]
    objective: String,
    /// How the search's rollouts pick the next subtask (`earliest` or `uniform`).
    #[serde(default)]
    rollout: String,
    /// Whether the searches polished their incumbents (false in parts written before it).
    #[serde(default)]
    polish: bool,
    /// How the sampled worlds departed from the scene's models (none in parts written before
    /// the option).
    #[serde(default)]
    world: experiments::WorldShift,
    z: u32,
    skipped: Vec<SkippedMethod>,
}

/// A part of a sharded comparison, as `compare --shard` writes it.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
struct ComparePart {
    header: CompareHeader,
    methods: Vec<MethodValues>,
}

/// Options of `umbrella scale`.
#[derive(Args)]
pub(crate) struct ScaleArgs {
    /// Base scene.
    #[arg(long, default_value = "scene-1")]
    scene: String,
    /// Search budget per configuration, seconds (convergence is measured within it).
    #[arg(long, default_value_t = 30.0)]
    budget: f64,
    /// Print JSON.
    #[arg(long)]
    json: bool,
    /// Only these robots-per-type counts (comma-separated); default 4,8,12.
    #[arg(long, value_delimiter = ',')]
    robots: Option<Vec<usize>>,
    /// How the search's rollouts pick the next subtask (see `plan --rollout`).
    #[arg(long, default_value = "earliest", value_parser = ["earliest", "uniform"])]
    rollout: String,
    /// Search with the tree alone (no polish of the incumbent; see `plan --no-polish`).
    #[arg(long)]
    no_polish: bool,
    /// Run only part K of N of the configurations (the i-th with i mod N = K - 1) and write
    /// them to `--partial`; `umbrella merge` combines the parts into the whole table.
    #[arg(long, requires = "partial")]
    shard: Option<Shard>,
    /// Where a `--shard` run writes its part (JSON).
    #[arg(long, requires = "shard")]
    partial: Option<PathBuf>,
}

/// A part of a sharded `scale`: `(configuration index, row)`.
#[derive(serde::Serialize, serde::Deserialize)]
struct ScalePart {
    budget_s: f64,
    rows: Vec<(usize, experiments::ScaleRow)>,
}

/// Options of `umbrella convergence`.
#[derive(Args)]
pub(crate) struct ConvergenceArgs {
    /// Scene name or TOML file.
    #[arg(long, default_value = "scene-1")]
    scene: String,
    /// Search budget per curve, seconds.
    #[arg(long, default_value_t = 10.0)]
    budget: f64,
    /// Output directory for convergence.svg and convergence.csv.
    #[arg(long, default_value = "out")]
    out: PathBuf,
}

fn bar(len: u64, hidden: bool) -> Result<ProgressBar> {
    let bar = if hidden {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(len)
    };
    bar.set_style(
        ProgressStyle::with_template("{msg:10} [{bar:30}] {pos}/{len} ({eta})")
            .map_err(|e| anyhow!("{e}"))?,
    );
    Ok(bar)
}

/// Runs `umbrella compare`.
pub(crate) fn compare(args: CompareArgs) -> Result<()> {
    let mut scenario = Scenario::load(&args.scene)?;
    if let Some(z) = args.z {
        scenario.params.samples = z;
    }
    args.planner.apply_to_scene(&mut scenario)?;
    let requested = args
        .methods
        .iter()
        .map(|m| Method::parse(m).ok_or_else(|| anyhow!("--methods: unknown method `{m}` (known: Ours, NU, NTP, MILP, BnB, Ours-G, Ours-P10, CS)")))
        .collect::<Result<Vec<_>>>()?;
    if args.samples == 0 {
        bail!("--samples must be at least 1");
    }
    let world = args.world.resolve()?;
    // Methods this build lacks (MILP without `--features milp`) are left out with a note, unless
    // nothing else was asked for.
    let (methods, skipped) = experiments::available_methods(&requested);
    if methods.is_empty()
        && let Some(first) = skipped.first()
    {
        bail!("--methods {}: {}", first.name, first.reason);
    }
    for s in &skipped {
        eprintln!("compare: skipping {}: {}", s.name, s.reason);
    }
    let mode = if args.mode == "online" {
        Mode::Online
    } else {
        Mode::T0
    };
    let mut run = experiments::search_options(
        &scenario,
        args.budget,
        (args.iterations > 0).then_some(args.iterations),
    );
    args.planner.apply_to_options(&mut run)?;
    let protocol = ProtocolChoice::parse(&args.protocol).ok_or_else(|| {
        anyhow!(
            "--protocol {}: expected paper, full or event-only",
            args.protocol
        )
    })?;
    let predictor = args
        .predictor
        .as_deref()
        .map(|p| {
            p.parse::<PredictorChoice>()
                .map_err(|e| anyhow!("--predictor: {e}"))
        })
        .transpose()?;
    let shard = args.shard.unwrap_or(Shard::WHOLE);
    // The recurrent predictors the methods need, trained once and cached for scenes without
    // shipped weights.
    let mut kinds = Vec::new();
    if methods
        .iter()
        .any(|m| matches!(m, Method::Ours | Method::Nu | Method::OursP10))
    {
        kinds.extend(crate::session::predictor_cache::kinds_of(predictor));
    }
    if methods.contains(&Method::OursG) {
        kinds.push(planner::predict::RnnKind::Gru);
    }
    let weights = crate::session::predictor_cache::weights_for(&scenario, &kinds, args.json)?;
    let opts = CompareOptions {
        methods: methods.clone(),
        samples: args.samples,
        mode,
        seed: args.seed,
        run,
        protocol,
        predictor,
        shard,
        weights,
        world,
    };
    let runs = methods
        .iter()
        .filter(|m| mode == Mode::Online || !m.online_only())
        .count();
    let worlds = (0..args.samples).filter(|&i| shard.owns(i)).count();
    let progress = bar((runs * worlds) as u64, args.json)?;
    progress.set_message(args.mode.clone());
    let values = experiments::compare_values(
        &scenario,
        &CpuBackend,
        &opts,
        crate::session::interrupt::flag(),
        &|| progress.inc(1),
    )
    .map_err(|e| anyhow!(e))?;
    progress.finish_and_clear();
    if crate::session::interrupt::requested() {
        eprintln!(
            "interrupted: the rows below cover the samples finished before Ctrl-C (see \
             `complete`)"
        );
    }
    let header = CompareHeader {
        scene: scenario.name.clone(),
        mode: args.mode.clone(),
        samples: args.samples,
        protocol: protocol.name().to_string(),
        region_rule: args.planner.region_rule.clone(),
        execution: args.planner.execution.clone(),
        sampling: args.planner.sampling.clone(),
        objective: args.planner.objective.clone(),
        rollout: args.planner.rollout.clone(),
        polish: !args.planner.no_polish,
        world,
        z: scenario.params.samples,
        skipped,
    };
    if let Some(path) = &args.partial {
        let part = ComparePart {
            header,
            methods: values,
        };
        return crate::session::parts::write(path, "compare", shard, &part);
    }
    let rows: Vec<MethodStats> = values.iter().map(MethodValues::stats).collect();
    print_comparison(&header, &rows, args.json)
}

/// Prints a comparison's rows (a table, or JSON with its header).
fn print_comparison(header: &CompareHeader, rows: &[MethodStats], json: bool) -> Result<()> {
    if json {
        let mut out = serde_json::to_value(header)?;
        out["methods"] = serde_json::to_value(rows)?;
        println!("{}", serde_json::to_string_pretty(&out)?);
        return Ok(());
    }
    let online = header.mode == "online";
    println!(
        "{} ({} mode, {} samples, {} regions, {} sampling, {} rollouts{}, z = {}): average \
         makespan over {} per method",
        header.scene,
        header.mode,
        header.samples,
        header.region_rule,
        header.sampling,
        header.rollout,
        if header.polish { ", polished" } else { "" },
        header.z,
        header.objective
    );
    println!(
        "{:10} {:>9} {:>10} {:>10} {:>10} {:>9}  protocol",
        "method", "mean [s]", "var [s²]", "first [s]", "conv. [s]", "complete"
    );
    for r in rows {
        let protocol = if online { r.protocol } else { "(plans once)" };
        println!(
            "{:10} {:9.2} {:10.2} {:10.3} {:10.3} {:>4}/{:<4}  {protocol}",
            r.name, r.mean, r.variance, r.first_solution_s, r.convergence_s, r.completed, r.samples
        );
    }
    // Online worlds whose planning failed at some moment: held and retried, never aborted.
    for r in rows.iter().filter(|r| r.held_worlds > 0) {
        println!(
            "{}: robots held after a planning failure in {} of {} worlds, {:.1} s in all",
            r.name, r.held_worlds, r.samples, r.held_s
        );
    }
    Ok(())
}

/// `umbrella merge` of `compare` parts: prints what the whole comparison prints (the t = 0
/// search times are part 1's: every part repeats the same search).
pub(crate) fn merge_compare(args: crate::options::MergeArgs) -> Result<()> {
    let parts: Vec<ComparePart> = crate::session::parts::read_all(&args.parts, "compare")?;
    let first = &parts[0];
    let rows: Vec<MethodStats> = first
        .methods
        .iter()
        .enumerate()
        .map(|(m, base)| {
            let mut merged = MethodValues {
                values: Vec::new(),
                held: Vec::new(),
                ..base.clone()
            };
            for part in &parts {
                merged.values.extend(part.methods[m].values.iter());
                merged.held.extend(part.methods[m].held.iter());
            }
            merged.stats()
        })
        .collect();
    print_comparison(&first.header, &rows, args.json)
}

/// Runs `umbrella scale`.
pub(crate) fn scale(args: ScaleArgs) -> Result<()> {
    let base = Scenario::load(&args.scene)?;
    let mut run = experiments::search_options(&base, args.budget, None);
    run.rollout = crate::options::rollout_order(&args.rollout)?;
    run.mcts.polish = !args.no_polish;
    let robots = args.robots.unwrap_or_else(|| vec![4, 8, 12]);
    let mut points: Vec<(usize, usize, usize)> = Vec::new();
    for &k in &robots {
        for f in [8, 12, 16] {
            points.push((k, f, 3));
        }
        for m in [6, 9] {
            points.push((k, 16, m));
        }
    }
    let shard = args.shard.unwrap_or(Shard::WHOLE);
    let mine: Vec<(usize, (usize, usize, usize))> = points
        .into_iter()
        .enumerate()
        .filter(|(i, _)| shard.owns(*i))
        .collect();
    let progress = bar(mine.len() as u64, args.json)?;
    progress.set_message("scale");
    let mut rows = Vec::new();
    for (i, (k, f, m)) in mine {
        let row = experiments::scale_point(&base, &CpuBackend, k, f, m, &run);
        rows.push((i, row.map_err(|e| anyhow!(e))?));
        progress.inc(1);
    }
    progress.finish_and_clear();
    let part = ScalePart {
        budget_s: args.budget,
        rows,
    };
    match &args.partial {
        Some(path) => crate::session::parts::write(path, "scale", shard, &part),
        None => print_scale(part, args.json),
    }
}

/// `umbrella merge` of `scale` parts: the whole table, in configuration order.
pub(crate) fn merge_scale(args: crate::options::MergeArgs) -> Result<()> {
    let parts: Vec<ScalePart> = crate::session::parts::read_all(&args.parts, "scale")?;
    let budget_s = parts[0].budget_s;
    let mut rows: Vec<(usize, experiments::ScaleRow)> =
        parts.into_iter().flat_map(|p| p.rows).collect();
    rows.sort_by_key(|(i, _)| *i);
    print_scale(ScalePart { budget_s, rows }, args.json)
}

/// Prints Table II (a table, or JSON).
fn print_scale(part: ScalePart, json: bool) -> Result<()> {
    let rows: Vec<experiments::ScaleRow> = part.rows.into_iter().map(|(_, r)| r).collect();
    if json {
        println!(
            "{}",
            serde_json::to_string_pretty(
                &serde_json::json!({ "budget_s": part.budget_s, "rows": rows })
            )?
        );
        return Ok(());
    }
    println!(
        "Table II: time to first solution, convergence (last improvement of η* by > 0.5 % within {} s)",
        part.budget_s
    );
    println!(
        "{:>14} {:>3} {:>3} {:>9} {:>10} {:>10} {:>8} {:>8}",
        "(Gf,Gs,U)", "F", "M", "subtasks", "first [s]", "conv. [s]", "η* [s]", "nodes"
    );
    for r in &rows {
        println!(
            "{:>14} {:3} {:3} {:9} {:10.3} {:10.3} {:8.1} {:8}",
            format!("({0},{0},{0})", r.per_type),
            r.tasks,
            r.targets,
            r.subtasks,
            r.first_solution_s,
            r.convergence_s,
            r.eta,
            r.nodes
        );
    }
    Ok(())
}

/// Runs `umbrella convergence`.
pub(crate) fn convergence(args: ConvergenceArgs) -> Result<()> {
    let scenario = Scenario::load(&args.scene)?;
    let run = experiments::search_options(&scenario, args.budget, None);
    let curves = experiments::convergence(&scenario, &CpuBackend, &run, &[0.0, 0.3, 0.6, 1.0])
        .map_err(|e| anyhow!(e))?;
    std::fs::create_dir_all(&args.out)?;
    let mut csv = String::from("epsilon,zeta,time_s,eta\n");
    for c in &curves {
        for (t, e) in &c.points {
            csv.push_str(&format!("{},{},{t:.6},{e:.4}\n", c.epsilon, c.zeta));
        }
    }
    std::fs::write(args.out.join("convergence.csv"), csv)?;
    let svg = args.out.join("convergence.svg");
    planner::report::convergence_svg(&curves, args.budget, &svg)?;
    for c in &curves {
        let last = c.points.last().map_or(f64::NAN, |p| p.1);
        println!(
            "ε = {:.1}, ζ filter {:3}: η* = {last:.1} s, {} nodes, converged at {:.2} s",
            c.epsilon,
            if c.zeta { "on" } else { "off" },
            c.nodes,
            c.convergence_s
        );
    }
    println!(
        "wrote {} and {}",
        svg.display(),
        args.out.join("convergence.csv").display()
    );
    Ok(())
}
