//! `umbrella bench`: rollout throughput per backend, search quality with leaf batching, and
//! plan quality against the baselines (`bench quality`, in [`quality`]).

mod quality;

pub(crate) use quality::merge as merge_quality;

use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use clap::Subcommand;
use gpu_rollouts::{Backend, CpuBackend, PlanRequest, WgpuBackend};
use indicatif::{ProgressBar, ProgressStyle};
use planner::batch::PlanningProblem;
use planner::mcts::{MctsParams, search_with_leaf_batch};
use planner::online::{OnlinePlanner, RunOptions, SimWorld};
use planner::scene::Scenario;

/// Benchmarks.
#[derive(Subcommand)]
pub(crate) enum BenchCmd {
    /// Simulations per second (ε-greedy rollout + z-sample evaluation + CVaR) on a scene's
    /// problem at t = 0, with the backend's kernel time against wall time.
    Rollouts(RolloutArgs),
    /// The t = 0 search per case and backend side by side: time to the first plan and to
    /// within 1 % of the best η* of the budget, iterations/s, simulations/s, batch sizes.
    Search(SearchBenchArgs),
    /// Plan quality against the baselines on generated layouts per uncertainty cell, with
    /// paired bootstrap intervals (JSON and SVG under --out).
    Quality(Box<quality::QualityArgs>),
}

/// Options of `bench rollouts`.
#[derive(clap::Args)]
pub(crate) struct RolloutArgs {
    /// Scene name or TOML file.
    #[arg(long, default_value = "scene-1")]
    scene: String,
    /// Backend: cpu, or gpu (the wgpu backend; an error when no adapter exists).
    #[arg(long, default_value = "cpu", value_parser = ["cpu", "gpu"])]
    backend: String,
    /// Plans per batch; several (comma-separated) measure each in turn.
    #[arg(long, default_value = "1024", value_delimiter = ',')]
    batch: Vec<usize>,
    /// Sampled target trajectories z per plan; several (comma-separated) measure each in
    /// turn (the first z samples of the largest).
    #[arg(long, default_value = "50", value_delimiter = ',')]
    z: Vec<u32>,
    /// Timed batches per size (after one untimed warm-up batch).
    #[arg(long, default_value_t = 5)]
    repeat: usize,
    /// World seed of the scene's problem.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// How the rollouts pick the next subtask (see `plan --rollout`). A batch that passes a
    /// software adapter's loop limit is an error here, since a benchmark must not measure the
    /// CPU instead.
    #[arg(long, default_value = "earliest", value_parser = ["earliest", "uniform"])]
    rollout: String,
    /// How robots reach their targets in Eval's sampled worlds (see `run --execution`).
    #[arg(long, default_value = "pursuit", value_parser = ["pursuit", "intercept", "rendezvous"])]
    execution: String,
    /// Print one JSON object per batch size.
    #[arg(long)]
    json: bool,
}

/// Options of `bench search`.
#[derive(clap::Args)]
pub(crate) struct SearchBenchArgs {
    /// Cases, comma-separated: a scene name or TOML file; `table2-K-F-M`, scene-1 scaled as in
    /// Table II (K robots per type, F tasks, M moving targets); `wide`, the same with 32 robots
    /// per type, 20 tasks and 12 moving targets (96 robots, 32 subtasks).
    #[arg(
        long,
        default_value = "scene-1,table2-4-16-3,table2-4-16-6,wide",
        value_delimiter = ','
    )]
    cases: Vec<String>,
    /// Backends side by side, comma-separated (cpu, gpu); a GPU that cannot start is reported
    /// and skipped.
    #[arg(long, default_value = "cpu,gpu", value_delimiter = ',', value_parser = ["cpu", "gpu"])]
    backends: Vec<String>,
    /// Leaf-batch sizes to compare (1 = the sequential search), comma-separated; default: each
    /// backend's own.
    #[arg(long, value_delimiter = ',')]
    leaf_batch: Option<Vec<usize>>,
    /// Wall-clock budget per search, seconds: "converged" is measured against the best η
    /// found within it.
    #[arg(long, default_value_t = 60.0)]
    budget: f64,
    /// Search seeds 0..N.
    #[arg(long, default_value_t = 1)]
    seeds: u64,
    /// Extra rollouts per simulated child.
    #[arg(long, default_value_t = 0)]
    extra_rollouts: usize,
    /// Search without transpositions (every partial assignment its own node).
    #[arg(long)]
    no_transpositions: bool,
    /// Search with the tree alone (no polish of the incumbent; see `plan --no-polish`).
    #[arg(long)]
    no_polish: bool,
    /// Plans the polish may simulate per plan the tree simulates (default: the search's own;
    /// see `MctsParams::polish_share`).
    #[arg(long)]
    polish_share: Option<u32>,
    /// Polish without kicks (see `MctsParams::polish_kicks`).
    #[arg(long)]
    no_kicks: bool,
    /// With leaf batches, wait for each batch's results before selecting the next (by default
    /// the next batch is selected while the backend simulates the current one).
    #[arg(long)]
    no_overlap: bool,
    /// Rollout orders side by side, comma-separated (`earliest`, `uniform`; see `plan
    /// --rollout`).
    #[arg(long, default_value = "earliest", value_delimiter = ',', value_parser = ["earliest", "uniform"])]
    rollout: Vec<String>,
    /// How robots reach their targets in Eval's sampled worlds (see `run --execution`;
    /// default: each case's own). On lavapipe, pursuit on scene-1-sized problems passes the
    /// software adapter's loop limit and its batches run on the CPU; rendezvous stays on it.
    #[arg(long, value_parser = ["pursuit", "intercept", "rendezvous"])]
    execution: Option<String>,
    /// Print JSON (one array of rows).
    #[arg(long)]
    json: bool,
}

/// Runs a `bench` subcommand.
pub(crate) fn run(cmd: BenchCmd) -> Result<()> {
    match cmd {
        BenchCmd::Rollouts(args) => rollouts(args),
        BenchCmd::Search(args) => search(args),
        BenchCmd::Quality(args) => quality::run(*args),
    }
}

/// The scene's planning problem at t = 0 with `z` samples (None: the scene's).
fn problem_at_t0(scene: &str, seed: u64, z: Option<u32>) -> Result<PlanningProblem> {
    let mut scenario = Scenario::load(scene)?;
    if let Some(z) = z {
        if z == 0 {
            bail!("--z must be at least 1");
        }
        scenario.params.samples = z;
    }
    let mut world = SimWorld::new(&scenario, seed, scenario.horizon_steps() + 1, Vec::new());
    let opts = RunOptions::for_scenario(&scenario);
    let mut planner = OnlinePlanner::new(&scenario, &CpuBackend, opts)?;
    planner
        .initial_problem(&mut world)
        .map_err(|e| anyhow!("{scene}: {e}"))
}

/// The requested backend; `gpu` without an adapter is an error here (a benchmark must not
/// silently measure the CPU).
/// A backend, and the GPU backend behind it when it is one (for its statistics).
type BenchBackend = (Box<dyn Backend>, Option<std::sync::Arc<WgpuBackend>>);

fn bench_backend(name: &str) -> Result<BenchBackend> {
    match name {
        "gpu" => {
            let g = std::sync::Arc::new(WgpuBackend::new().context("--backend gpu")?);
            Ok((Box::new(g.clone()), Some(g)))
        }
        _ => Ok((Box::new(CpuBackend), None)),
    }
}

fn bar(len: u64, hidden: bool, what: &str) -> Result<ProgressBar> {
    let bar = if hidden {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(len)
    };
    bar.set_style(
        ProgressStyle::with_template(&format!(
            "{{spinner}} {what} [{{bar:30}}] {{pos}}/{{len}} {{msg}}"
        ))
        .map_err(|e| anyhow!("{e}"))?,
    );
    Ok(bar)
}

fn rollouts(args: RolloutArgs) -> Result<()> {
    if args.batch.contains(&0) {
        bail!("--batch must be at least 1");
    }
    if args.repeat == 0 {
        bail!("--repeat must be at least 1");
    }
    let largest = args.z.iter().copied().max().unwrap_or(0);
    if args.z.contains(&0) || largest == 0 {
        bail!("--z must be at least 1");
    }
    let mut pp = problem_at_t0(&args.scene, args.seed, Some(largest))?;
    pp.problem.rollout = crate::options::rollout_order(&args.rollout)?;
    pp.problem.execution = gpu_rollouts::Execution::parse(&args.execution)
        .ok_or_else(|| anyhow!("--execution {}: unknown", args.execution))?;
    let (backend, gpu) = bench_backend(&args.backend)?;
    let adapter = match &gpu {
        Some(g) => g.adapter_name().to_string(),
        None => backend.name(),
    };
    let kernels = gpu.as_ref().map(|g| g.kernels());
    if let Some(g) = &gpu
        && !args.json
    {
        println!("{}: {}", g.adapter_name(), g.self_check());
    }
    let progress = bar(
        (args.z.len() * args.batch.len() * (args.repeat + 1)) as u64,
        args.json,
        "batches",
    )?;
    let mut rows = Vec::new();
    for (&z, &batch) in args
        .z
        .iter()
        .flat_map(|z| args.batch.iter().map(move |b| (z, b)))
    {
        let mut problem = pp.problem.clone();
        problem.keep_samples(z);
        let plans: Vec<PlanRequest> = (0..batch as u32)
            .map(|seed| PlanRequest {
                assigned: Vec::new(),
                seed,
            })
            .collect();
        progress.set_message(format!("z {z}, batch {batch}"));
        // Warm-up: JIT compilation, buffer allocation, problem upload.
        backend.run(&problem, &plans)?;
        progress.inc(1);
        if let Some(g) = &gpu {
            g.take_stats();
        }
        let started = Instant::now();
        for _ in 0..args.repeat {
            backend.run(&problem, &plans)?;
            progress.inc(1);
        }
        let wall = started.elapsed().as_secs_f64() / args.repeat as f64;
        let stats = gpu.as_ref().map(|g| g.take_stats());
        if let Some(s) = &stats
            && s.cpu_plans > 0
        {
            bail!(
                "the GPU ran only part of the batches ({} plans on the CPU): {}",
                s.cpu_plans,
                gpu.as_ref()
                    .and_then(|g| g.failure())
                    .unwrap_or_else(|| "unsupported problem".into())
            );
        }
        let per_batch = |ms: Option<f64>| ms.map(|ms| ms / args.repeat as f64);
        let (gpu_ms, rollout_ms, evaluate_ms) = match &stats {
            Some(s) => (
                per_batch(s.gpu_ms),
                per_batch(s.rollout_ms),
                per_batch(s.evaluate_ms),
            ),
            None => (None, None, None),
        };
        rows.push(serde_json::json!({
            "backend": args.backend,
            "adapter": adapter,
            "kernels": kernels,
            "scene": args.scene,
            "batch": batch,
            "z": z,
            "rollout": args.rollout,
            "simulations_per_second": batch as f64 / wall,
            "gpu_ms": gpu_ms,
            "rollout_ms": rollout_ms,
            "evaluate_ms": evaluate_ms,
            "wall_ms": wall * 1e3,
            "plan_samples_per_second": (batch as f64 * z as f64) / wall,
            // The kernels' time per simulated (plan, sample) pair.
            "kernel_us_per_plan_sample": gpu_ms.map(|ms| ms * 1e3 / (batch as f64 * z as f64)),
            "host_ms": stats.as_ref().map(|s| s.host_ms / args.repeat as f64),
            // Evaluation rounds submitted again per batch for samples a software adapter's
            // loop limit cut short (they go on from saved states).
            "extra_rounds": stats.as_ref().map(|s| s.extra_rounds as f64 / args.repeat as f64),
        }));
    }
    progress.finish_and_clear();
    for row in &rows {
        if args.json {
            println!("{row}");
        } else {
            println!(
                "{} on {}: batch {:6}, z = {:4}: {:>12.0} simulations/s, wall {:9.3} ms/batch, GPU {}",
                args.scene,
                adapter,
                row["batch"],
                row["z"],
                row["simulations_per_second"].as_f64().unwrap_or(0.0),
                row["wall_ms"].as_f64().unwrap_or(0.0),
                match (
                    row["gpu_ms"].as_f64(),
                    row["rollout_ms"].as_f64(),
                    row["evaluate_ms"].as_f64(),
                    row["kernel_us_per_plan_sample"].as_f64(),
                ) {
                    (Some(ms), Some(r), Some(e), Some(us)) => format!(
                        "{ms:.3} ms/batch (rollout {r:.3}, evaluate {e:.3}; {us:.2} µs per plan-sample)"
                    ),
                    _ => "n/a".to_string(),
                },
            );
        }
    }
    Ok(())
}

/// The t = 0 problem of a `bench search` case (see [`SearchBenchArgs::cases`]).
fn case_problem(case: &str) -> Result<PlanningProblem> {
    let scaled = match case {
        "wide" => Some((32, 20, 12)),
        _ => case.strip_prefix("table2-").map(|rest| {
            let k: Vec<usize> = rest.split('-').filter_map(|x| x.parse().ok()).collect();
            match k[..] {
                [per_type, tasks, targets] => Ok((per_type, tasks, targets)),
                _ => Err(anyhow!(
                    "case `{case}`: expected table2-K-F-M (robots per type, tasks, moving targets)"
                )),
            }
        }).transpose()?,
    };
    let Some((per_type, tasks, targets)) = scaled else {
        return problem_at_t0(case, 1, None);
    };
    let base = Scenario::load("scene-1")?;
    let run = planner::experiments::search_options(&base, 1.0, None);
    planner::experiments::scaled_problem(&base, per_type, tasks, targets, &run)
        .map_err(|e| anyhow!("case `{case}`: {e}"))
}

/// A backend that records the size of every batch it runs.
struct BatchSizes<'a> {
    inner: &'a dyn Backend,
    sizes: std::sync::Mutex<Vec<usize>>,
}

impl Backend for BatchSizes<'_> {
    fn name(&self) -> String {
        self.inner.name()
    }
    fn preferred_leaf_batch(&self) -> usize {
        self.inner.preferred_leaf_batch()
    }
    fn frees_the_cpu(&self) -> bool {
        self.inner.frees_the_cpu()
    }
    fn takes_screened_batches(&self) -> bool {
        self.inner.takes_screened_batches()
    }
    fn run(
        &self,
        problem: &gpu_rollouts::Problem,
        plans: &[PlanRequest],
    ) -> Result<Vec<gpu_rollouts::PlanOutcome>, gpu_rollouts::BackendError> {
        self.record(plans.len());
        self.inner.run(problem, plans)
    }
    fn run_screened(
        &self,
        problem: &gpu_rollouts::Problem,
        plans: &[PlanRequest],
        screen: &gpu_rollouts::sim::Screen,
    ) -> Result<Vec<gpu_rollouts::sim::Screened>, gpu_rollouts::BackendError> {
        self.record(plans.len());
        self.inner.run_screened(problem, plans, screen)
    }
}

impl BatchSizes<'_> {
    fn record(&self, size: usize) {
        if let Ok(mut sizes) = self.sizes.lock() {
            sizes.push(size);
        }
    }
}

/// The median of `sizes` (the mean of the middle two for an even count; 0 for none).
fn median(sizes: &[usize]) -> f64 {
    let mut s = sizes.to_vec();
    s.sort_unstable();
    match s.len() {
        0 => 0.0,
        n if n % 2 == 1 => s[n / 2] as f64,
        n => (s[n / 2 - 1] + s[n / 2]) as f64 / 2.0,
    }
}

/// What a GPU backend did during one search of `secs` seconds: its calls, the host's and the
/// device's time per call (timestamp queries, when the adapter has them), and the share of
/// the search the device was idle (no kernel running).
fn device_row(s: &gpu_rollouts::GpuStats, secs: f64) -> serde_json::Value {
    let calls = s.batches.max(1) as f64;
    serde_json::json!({
        "calls": s.batches,
        "plans": s.plans,
        "host_ms_per_call": s.host_ms / calls,
        "wait_ms_per_call": s.wait_ms / calls,
        "wall_ms_per_call": s.wall_ms / calls,
        "device_ms_per_call": s.gpu_ms.map(|ms| ms / calls),
        "host_share_of_device": s.gpu_ms.map(|ms| s.host_ms / ms.max(1e-9)),
        "idle_share": s.gpu_ms.map(|ms| (1.0 - ms / (secs * 1e3)).max(0.0)),
        "max_in_flight": s.max_in_flight,
        "cpu_plans": s.cpu_plans,
        "cut_short_batches": s.cut_short_batches,
        "disputed_plans": s.disputed_plans,
    })
}

/// The first time η* came within `fraction` of `final_eta`.
fn time_within(history: &[(Duration, f32)], final_eta: f32, fraction: f32) -> Duration {
    history
        .iter()
        .find(|(_, eta)| *eta <= final_eta * (1.0 + fraction))
        .map_or(Duration::ZERO, |(t, _)| *t)
}

fn search(args: SearchBenchArgs) -> Result<()> {
    if !(args.budget > 0.0) {
        bail!("--budget must be positive");
    }
    if args.cases.is_empty() || args.backends.is_empty() || args.seeds == 0 {
        bail!("--cases, --backends and --seeds need at least one value");
    }
    if args
        .leaf_batch
        .as_ref()
        .is_some_and(|l| l.is_empty() || l.contains(&0))
    {
        bail!("--leaf-batch sizes must be at least 1");
    }
    let mut backends: Vec<(String, BenchBackend)> = Vec::new();
    for name in &args.backends {
        match bench_backend(name) {
            Ok((backend, gpu)) => {
                let label = gpu
                    .as_ref()
                    .map_or(backend.name(), |g| g.adapter_name().to_string());
                backends.push((label, (backend, gpu)));
            }
            Err(e) => eprintln!("{name}: skipped ({e:#})"),
        }
    }
    if backends.is_empty() {
        bail!("no backend could start");
    }
    let mut problems: Vec<(String, PlanningProblem)> = Vec::new();
    for case in &args.cases {
        let pp = case_problem(case)?;
        for name in &args.rollout {
            let mut pp = pp.clone();
            pp.problem.rollout = crate::options::rollout_order(name)?;
            if let Some(e) = &args.execution {
                pp.problem.execution = gpu_rollouts::Execution::parse(e)
                    .ok_or_else(|| anyhow!("--execution {e}: unknown"))?;
            }
            problems.push((case.clone(), pp));
        }
    }
    let batches_of = |b: &dyn Backend| {
        args.leaf_batch
            .clone()
            .unwrap_or_else(|| vec![b.preferred_leaf_batch()])
    };
    let total: usize = backends
        .iter()
        .map(|(_, (b, _))| batches_of(b.as_ref()).len())
        .sum::<usize>()
        * problems.len()
        * args.seeds as usize;
    let progress = bar(total as u64, args.json, "searches")?;
    let stop = crate::session::interrupt::flag();
    let mut rows = Vec::new();
    'all: for (case, pp) in &problems {
        for (label, (backend, gpu)) in &backends {
            for leaves in batches_of(backend.as_ref()) {
                for seed in 0..args.seeds {
                    if stop.load(std::sync::atomic::Ordering::Relaxed) {
                        break 'all;
                    }
                    progress.set_message(format!(
                        "{case} on {label}, leaf batch {leaves}, seed {seed}"
                    ));
                    let counted = BatchSizes {
                        inner: backend.as_ref(),
                        sizes: Default::default(),
                    };
                    if let Some(g) = gpu {
                        g.take_stats();
                    }
                    let params = MctsParams {
                        budget: Duration::from_secs_f64(args.budget),
                        max_iterations: None,
                        extra_rollouts: args.extra_rollouts,
                        seed,
                        transpositions: !args.no_transpositions,
                        overlap: !args.no_overlap,
                        polish: !args.no_polish,
                        polish_share: args
                            .polish_share
                            .unwrap_or(MctsParams::default().polish_share),
                        polish_kicks: !args.no_kicks,
                        ..MctsParams::default()
                    };
                    let r =
                        search_with_leaf_batch(&pp.problem, &pp.vstar, &counted, &params, leaves)
                            .map_err(|e| {
                            crate::session::exit::RunFailed(format!("{case} on {label}: {e}"))
                        })?;
                    let sizes = counted.sizes.into_inner().unwrap_or_default();
                    let secs = r.elapsed.as_secs_f64().max(1e-9);
                    let device = gpu.as_ref().map(|g| device_row(&g.take_stats(), secs));
                    rows.push(serde_json::json!({
                        "case": case,
                        "backend": label,
                        "robots": pp.problem.robots.len(),
                        "subtasks": pp.problem.subtasks.len(),
                        "targets": pp.problem.targets.len(),
                        "groups": pp.problem.groups.len(),
                        "samples": pp.problem.samples,
                        "leaf_batch": leaves,
                        "rollout": pp.problem.rollout.name(),
                        "execution": format!("{:?}", pp.problem.execution).to_lowercase(),
                        "overlap": !args.no_overlap,
                        "transpositions": !args.no_transpositions,
                        "polish": !args.no_polish,
                        "polish_share": params.polish_share,
                        "polish_simulations": r.polish_simulations,
                        "polish_samples": r.polish_samples,
                        // Sampled worlds simulated: z per plan, fewer for the polish's
                        // screened-out plans.
                        "samples_per_s": ((r.simulations - r.polish_simulations) * pp.problem.samples as usize + r.polish_samples) as f64 / secs,
                        "polish_improvements": r.polish_improvements,
                        "polish_kicks": r.polish_kicks,
                        "seed": seed,
                        "budget_s": args.budget,
                        "eta": r.eta,
                        "first_plan_s": r.first_solution.as_secs_f64(),
                        "within_1pct_s": time_within(&r.history, r.eta, 0.01).as_secs_f64(),
                        "convergence_s": planner::experiments::convergence_time(&r.history, 0.005).as_secs_f64(),
                        "iterations": r.iterations,
                        "simulations": r.simulations,
                        "nodes": r.nodes,
                        "iterations_per_s": r.iterations as f64 / secs,
                        "simulations_per_s": r.simulations as f64 / secs,
                        // The backend's calls (the tree's, and the polish's where the backend
                        // takes them; beside a GPU they run on the CPU backend).
                        "batches": sizes.len(),
                        "mean_batch": sizes.iter().sum::<usize>() as f64 / sizes.len().max(1) as f64,
                        "median_batch": median(&sizes),
                        "median_plan_samples": median(&sizes) * pp.problem.samples as f64,
                        "max_batch": sizes.iter().max().copied().unwrap_or(0),
                        "device": device,
                        "history": r.history.iter().map(|(t, eta)| (t.as_secs_f64(), *eta)).collect::<Vec<_>>(),
                    }));
                    progress.inc(1);
                }
            }
        }
    }
    progress.finish_and_clear();
    if args.json {
        println!("{}", serde_json::to_string_pretty(&rows)?);
        return Ok(());
    }
    println!(
        "{:<16} {:<22} {:<9} {:>6} {:>5} {:>7} {:>9} {:>8} {:>8} {:>8} {:>9} {:>7} {:>5}",
        "case",
        "backend",
        "rollout",
        "polish",
        "leaf",
        "η*",
        "first [s]",
        "1 % [s]",
        "conv [s]",
        "iter/s",
        "sims/s",
        "batch",
        "seed"
    );
    for r in &rows {
        // The polish's share of the simulations.
        let polish = match (r["polish"].as_bool(), r["simulations"].as_f64()) {
            (Some(true), Some(all)) if all > 0.0 => {
                let polished = r["polish_simulations"].as_f64().unwrap_or(0.0);
                format!("{:.0} %", 100.0 * polished / all)
            }
            _ => "off".to_string(),
        };
        println!(
            "{:<16} {:<22} {:<9} {:>6} {:>5} {:>7.2} {:>9.4} {:>8.3} {:>8.3} {:>8.0} {:>9.0} {:>7.1} {:>5}",
            r["case"].as_str().unwrap_or(""),
            r["backend"].as_str().unwrap_or(""),
            r["rollout"].as_str().unwrap_or(""),
            polish,
            r["leaf_batch"],
            r["eta"].as_f64().unwrap_or(f64::NAN),
            r["first_plan_s"].as_f64().unwrap_or(f64::NAN),
            r["within_1pct_s"].as_f64().unwrap_or(f64::NAN),
            r["convergence_s"].as_f64().unwrap_or(f64::NAN),
            r["iterations_per_s"].as_f64().unwrap_or(f64::NAN),
            r["simulations_per_s"].as_f64().unwrap_or(f64::NAN),
            r["mean_batch"].as_f64().unwrap_or(f64::NAN),
            r["seed"],
        );
        if let Some(d) = r["device"].as_object() {
            let f = |k: &str| d.get(k).and_then(|v| v.as_f64()).unwrap_or(f64::NAN);
            println!(
                "    {} calls, plans per call median {:.0} (mean {:.1}), plan-samples per call \
                 median {:.0}; per call: host {:.3} ms, device {:.3} ms, waited {:.3} ms; device \
                 idle {:.1} % of the search; at most {} calls in flight; {} plans on the CPU",
                r["batches"],
                r["median_batch"].as_f64().unwrap_or(f64::NAN),
                r["mean_batch"].as_f64().unwrap_or(f64::NAN),
                r["median_plan_samples"].as_f64().unwrap_or(f64::NAN),
                f("host_ms_per_call"),
                f("device_ms_per_call"),
                f("wait_ms_per_call"),
                100.0 * f("idle_share"),
                d.get("max_in_flight").cloned().unwrap_or_default(),
                d.get("cpu_plans").cloned().unwrap_or_default(),
            );
        }
    }
    if stop.load(std::sync::atomic::Ordering::Relaxed) {
        eprintln!("interrupted: {} of {total} searches finished", rows.len());
    }
    Ok(())
}
