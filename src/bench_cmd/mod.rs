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
    /// η* of the t = 0 search at equal wall time, per leaf-batch size and seed.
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
    /// Sampled target trajectories z per plan.
    #[arg(long, default_value_t = 50)]
    z: u32,
    /// Timed batches per size (after one untimed warm-up batch).
    #[arg(long, default_value_t = 5)]
    repeat: usize,
    /// World seed of the scene's problem.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Print one JSON object per batch size.
    #[arg(long)]
    json: bool,
}

/// Options of `bench search`.
#[derive(clap::Args)]
pub(crate) struct SearchBenchArgs {
    /// Scene name or TOML file.
    #[arg(long, default_value = "scene-1")]
    scene: String,
    /// Backend: cpu or gpu.
    #[arg(long, default_value = "cpu", value_parser = ["cpu", "gpu"])]
    backend: String,
    /// Leaf-batch sizes to compare (1 = the sequential search), comma-separated.
    #[arg(long, default_value = "1,16,64", value_delimiter = ',')]
    leaf_batch: Vec<usize>,
    /// Wall-clock budget per search, seconds (the same for every configuration).
    #[arg(long, default_value_t = 2.0)]
    budget: f64,
    /// Search seeds 0..N.
    #[arg(long, default_value_t = 5)]
    seeds: u64,
    /// Extra rollouts per simulated child.
    #[arg(long, default_value_t = 0)]
    extra_rollouts: usize,
    /// Print JSON.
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
    let pp = problem_at_t0(&args.scene, args.seed, Some(args.z))?;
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
        (args.batch.len() * (args.repeat + 1)) as u64,
        args.json,
        "batches",
    )?;
    let mut rows = Vec::new();
    for &batch in &args.batch {
        let plans: Vec<PlanRequest> = (0..batch as u32)
            .map(|seed| PlanRequest {
                assigned: Vec::new(),
                seed,
            })
            .collect();
        progress.set_message(format!("batch {batch}"));
        // Warm-up: JIT compilation, buffer allocation, problem upload.
        backend.run(&pp.problem, &plans)?;
        progress.inc(1);
        if let Some(g) = &gpu {
            g.take_stats();
        }
        let started = Instant::now();
        for _ in 0..args.repeat {
            backend.run(&pp.problem, &plans)?;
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
        let gpu_ms = stats
            .and_then(|s| s.gpu_ms)
            .map(|ms| ms / args.repeat as f64);
        rows.push(serde_json::json!({
            "backend": args.backend,
            "adapter": adapter,
            "kernels": kernels,
            "scene": args.scene,
            "batch": batch,
            "z": args.z,
            "simulations_per_second": batch as f64 / wall,
            "gpu_ms": gpu_ms,
            "wall_ms": wall * 1e3,
        }));
    }
    progress.finish_and_clear();
    for row in &rows {
        if args.json {
            println!("{row}");
        } else {
            println!(
                "{} on {}: batch {:6}, z = {}: {:>12.0} simulations/s, wall {:9.3} ms/batch, GPU {}",
                args.scene,
                adapter,
                row["batch"],
                args.z,
                row["simulations_per_second"].as_f64().unwrap_or(0.0),
                row["wall_ms"].as_f64().unwrap_or(0.0),
                row["gpu_ms"]
                    .as_f64()
                    .map_or("n/a".to_string(), |ms| format!("{ms:.3} ms/batch")),
            );
        }
    }
    Ok(())
}

fn search(args: SearchBenchArgs) -> Result<()> {
    if !(args.budget > 0.0) {
        bail!("--budget must be positive");
    }
    if args.leaf_batch.is_empty() || args.seeds == 0 {
        bail!("--leaf-batch and --seeds need at least one value");
    }
    let pp = problem_at_t0(&args.scene, 1, None)?;
    let (backend, _gpu) = bench_backend(&args.backend)?;
    let progress = bar(
        args.leaf_batch.len() as u64 * args.seeds,
        args.json,
        "searches",
    )?;
    let mut rows = Vec::new();
    for &leaves in &args.leaf_batch {
        let mut etas = Vec::new();
        for seed in 0..args.seeds {
            let params = MctsParams {
                budget: Duration::from_secs_f64(args.budget),
                max_iterations: None,
                extra_rollouts: args.extra_rollouts,
                seed,
                ..MctsParams::default()
            };
            progress.set_message(format!("leaf batch {leaves}, seed {seed}"));
            let r =
                search_with_leaf_batch(&pp.problem, &pp.vstar, backend.as_ref(), &params, leaves)?;
            etas.push(r.eta as f64);
            rows.push(serde_json::json!({
                "backend": args.backend,
                "leaf_batch": leaves,
                "seed": seed,
                "eta": r.eta,
                "iterations": r.iterations,
                "simulations": r.simulations,
                "nodes": r.nodes,
                "elapsed_s": r.elapsed.as_secs_f64(),
            }));
            progress.inc(1);
        }
        let mean = etas.iter().sum::<f64>() / etas.len() as f64;
        if !args.json {
            progress.suspend(|| {
                println!(
                    "{} on {}, budget {} s, leaf batch {leaves:4}: η* mean {mean:.2} s over {} seeds [{}]",
                    args.scene,
                    backend.name(),
                    args.budget,
                    etas.len(),
                    etas.iter()
                        .map(|e| format!("{e:.2}"))
                        .collect::<Vec<_>>()
                        .join(", ")
                )
            });
        }
    }
    progress.finish_and_clear();
    if args.json {
        println!("{}", serde_json::to_string_pretty(&rows)?);
    }
    Ok(())
}
