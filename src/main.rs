//! The `umbrella` command-line interface: argument parsing, wiring, progress and output.
//! No planning logic lives here.

mod bag_cmd;
mod bench_cmd;
mod bridge_cmd;
mod experiment_cmd;
mod interrupt;
mod loop_cmd;
mod ltl_cmd;
mod options;
mod pace;
mod predict_cmd;
mod quality_cmd;
mod replay_cmd;
mod report_cmd;
mod ros1_cmd;

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result, anyhow, bail};
use clap::{Parser, Subcommand};
use gpu_rollouts::{Backend, CpuBackend};
use planner::online::{RunOptions, RunReport, SimWorld};
use planner::scene::{Scenario, builtin_names};

#[derive(Parser)]
#[command(
    name = "umbrella",
    version,
    about = "Online multi-robot task planning for sc-LTL missions over moving targets (UMBRELLA)"
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand)]
enum Command {
    /// Inspect scenes.
    Scene {
        #[command(subcommand)]
        action: SceneCmd,
    },
    /// Inspect and check task formulas.
    Ltl {
        #[command(subcommand)]
        action: ltl_cmd::LtlCmd,
    },
    /// Plan once at t = 0 and print the plan.
    Plan(PlanArgs),
    /// Run the whole online mission in the simulated world (the default command).
    Run(RunArgs),
    /// Re-run the online loop from a recording's observations and check it takes the
    /// recorded decisions (CPU backend, recorded seed and options).
    Replay(replay_cmd::ReplayArgs),
    /// Regenerate the plots and summary of a run directory from its run.mcap.
    Report(report_cmd::ReportArgs),
    /// Compare CP-MCTS with the baselines (Table I).
    Compare(experiment_cmd::CompareArgs),
    /// Scalability study: solution times vs robots, tasks and targets (Table II).
    Scale(experiment_cmd::ScaleArgs),
    /// Convergence of the t = 0 search for several ε, with and without ζ (Fig. 3).
    Convergence(experiment_cmd::ConvergenceArgs),
    /// Run the online loop live against a robot bus (mocap in, robot actions out).
    Bridge {
        #[command(subcommand)]
        bus: bridge_cmd::BridgeCmd,
    },
    /// Train, evaluate and plot the target predictors and their conformal regions.
    Predict {
        #[command(subcommand)]
        action: predict_cmd::PredictCmd,
    },
    /// Benchmarks: rollout throughput per backend, search quality with leaf batching.
    Bench {
        #[command(subcommand)]
        action: bench_cmd::BenchCmd,
    },
}

#[derive(Subcommand)]
enum SceneCmd {
    /// List the embedded scenes.
    List,
    /// Show a scene (embedded name or TOML file).
    Show {
        /// Scene name or file.
        scene: String,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Generate a random layout from a seed (scene TOML on stdout, or into a file).
    Generate(GenerateArgs),
}

/// Knobs of `umbrella scene generate` (see `planner::scene::generate`).
#[derive(clap::Args)]
struct GenerateArgs {
    /// Seed of the layout.
    #[arg(long)]
    seed: u64,
    /// Target speed as a fraction of the slowest capable robot's, in (0, 1).
    #[arg(long, default_value_t = planner::scene::GeneratorParams::default().speed_fraction)]
    speed_fraction: f64,
    /// Waypoint noise σ on every visited graph node, m (>= 0).
    #[arg(long, default_value_t = planner::scene::GeneratorParams::default().waypoint_noise)]
    noise: f64,
    /// Relative speed spread between trajectories, in [0, 1).
    #[arg(long, default_value_t = planner::scene::GeneratorParams::default().speed_spread)]
    spread: f64,
    /// Write the TOML to this file instead of stdout.
    #[arg(short = 'o', long)]
    output: Option<PathBuf>,
}

/// Search options shared by `plan` and `run`.
#[derive(clap::Args, Clone)]
struct SearchArgs {
    /// Scene name or TOML file.
    #[arg(long, default_value = "scene-1")]
    scene: String,
    /// Random seed (overrides the scene's).
    #[arg(long)]
    seed: Option<u64>,
    /// CP-MCTS time budget per search, seconds (overrides the scene's t_b).
    #[arg(long)]
    budget: Option<f64>,
    /// Iterations per search; the search stops at the budget or here, whichever is first.
    /// With a cap the plan does not depend on machine speed. 0 = time budget only.
    #[arg(long, default_value_t = 200)]
    iterations: usize,
    /// Number of sampled target trajectories z (overrides the scene's).
    #[arg(long)]
    samples: Option<u32>,
    #[command(flatten)]
    planner: options::PlannerArgs,
    /// When to replan besides new tasks, failures and first sightings: `full` (Alg. 2, also
    /// when the plan's metric degrades past (1+γ)·η*) or `event-only` (only those events).
    #[arg(long, default_value = "full", value_parser = ["full", "event-only"])]
    protocol: String,
    /// Rollout backend.
    #[arg(long, default_value = "cpu", value_parser = ["cpu", "gpu", "auto"])]
    backend: String,
    /// Target predictor (default: lstm when weights are shipped for the scene, else cv).
    #[arg(long, value_parser = ["lstm", "gru", "cv"])]
    predictor: Option<String>,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args)]
struct PlanArgs {
    #[command(flatten)]
    search: SearchArgs,
}

#[derive(clap::Args)]
struct RunArgs {
    #[command(flatten)]
    search: SearchArgs,
    /// Robot failure ROBOT@T (repeatable), e.g. --fail Gf2@40.
    #[arg(long = "fail")]
    fail: Vec<String>,
    /// Task priority TASK=W (repeatable): optimise the weighted makespan.
    #[arg(long = "priority")]
    priority: Vec<String>,
    /// Output directory for the Gantt chart and summary.
    #[arg(long, default_value = "out")]
    out: PathBuf,
    /// Stop the mission after this time, seconds.
    #[arg(long, default_value_t = 1000.0)]
    max_time: f64,
    /// Multiply the true targets' speeds in the simulated world by this factor (distribution
    /// shift: the predictor and its regions still assume the scene's model).
    #[arg(long, default_value_t = 1.0)]
    world_speed: f64,
    /// Run the simulated world at most F times as fast as real time (1 = real time), e.g. to
    /// watch it live or stop it by hand. Default: as fast as the planner allows.
    #[arg(long, value_name = "F")]
    pace: Option<f64>,
    /// Also write a ROS 1 bag of the run: poses on /vrpn_client_node/<name>/pose, goals on
    /// /<robot>/move_base_simple/goal, umbrella_msgs/Dispatch on /<robot>/umbrella/dispatch,
    /// stamped 1700000000 s + mission time (see ros1_bridge::bag).
    #[arg(long)]
    bag: Option<PathBuf>,
}

fn main() {
    let cli = Cli::parse();
    let result = match cli.command {
        None => run(RunArgs::default_args()),
        Some(Command::Scene { action }) => scene(action),
        Some(Command::Ltl { action }) => ltl_cmd::run(action),
        Some(Command::Plan(args)) => plan(args),
        Some(Command::Run(args)) => run(args),
        Some(Command::Replay(args)) => replay_cmd::run(args),
        Some(Command::Report(args)) => report_cmd::run(args),
        Some(Command::Compare(args)) => experiment_cmd::compare(args),
        Some(Command::Scale(args)) => experiment_cmd::scale(args),
        Some(Command::Convergence(args)) => experiment_cmd::convergence(args),
        Some(Command::Bridge { bus }) => bridge_cmd::run(bus),
        Some(Command::Predict { action }) => predict_cmd::run(action),
        Some(Command::Bench { action }) => bench_cmd::run(action),
    };
    if let Err(e) = result {
        eprintln!("error: {}", format!("{e:#}").replace('\n', " "));
        std::process::exit(2);
    }
}

impl RunArgs {
    fn default_args() -> RunArgs {
        match Cli::try_parse_from(["umbrella", "run"]).map(|c| c.command) {
            Ok(Some(Command::Run(a))) => a,
            _ => unreachable!("`umbrella run` always parses"),
        }
    }
}

fn load_scene(name: &str) -> Result<Scenario> {
    Ok(Scenario::load(name)?)
}

fn scene(action: SceneCmd) -> Result<()> {
    match action {
        SceneCmd::List => {
            for name in builtin_names() {
                let s = load_scene(name)?;
                println!("{name:10} {}", s.description.lines().next().unwrap_or(""));
            }
        }
        SceneCmd::Show { scene, json } => {
            let s = load_scene(&scene)?;
            if json {
                println!("{}", serde_json::to_string_pretty(&s)?);
            } else {
                print_scene(&s);
            }
        }
        SceneCmd::Generate(args) => generate_scene(&args)?,
    }
    Ok(())
}

/// `umbrella scene generate`: a bad knob is an error naming its flag.
fn generate_scene(args: &GenerateArgs) -> Result<()> {
    use planner::scene::{GenerateError, GeneratorParams};
    let params = GeneratorParams {
        seed: args.seed,
        speed_fraction: args.speed_fraction,
        waypoint_noise: args.noise,
        speed_spread: args.spread,
    };
    let generated = planner::scene::generate(&params).map_err(|e| {
        let flag = match e {
            GenerateError::SpeedFraction(_) => "--speed-fraction: ",
            GenerateError::WaypointNoise(_) => "--noise: ",
            GenerateError::SpeedSpread(_) => "--spread: ",
            _ => "",
        };
        anyhow!("{flag}{e}")
    })?;
    match &args.output {
        Some(path) => std::fs::write(path, &generated.toml)
            .with_context(|| format!("cannot write {}", path.display()))?,
        None => print!("{}", generated.toml),
    }
    Ok(())
}

fn print_scene(s: &Scenario) {
    println!("{} — {}", s.name, s.description);
    println!(
        "workspace [{}, {}] × [{}, {}] m, {} obstacles",
        s.workspace.min.x,
        s.workspace.max.x,
        s.workspace.min.y,
        s.workspace.max.y,
        s.obstacles.len()
    );
    for t in &s.robot_types {
        let count = s
            .robots
            .iter()
            .filter(|r| s.robot_types[r.robot_type].name == t.name)
            .count();
        println!(
            "robot type {:4} ×{count}: {:.1} m/s, {:?}, actions [{}]",
            t.name,
            t.max_speed,
            t.mobility,
            t.actions.join(", ")
        );
    }
    for t in &s.targets {
        println!(
            "target {:3} {:16} speed {:.2} m/s, appears at {} s",
            t.name,
            t.kind,
            t.motion.nominal_speed(),
            t.appears_at
        );
    }
    for c in &s.collaborations {
        println!(
            "collaboration {:10} [{}] for {} s",
            c.name,
            c.actions.join(", "),
            c.duration
        );
    }
    for t in &s.tasks {
        println!("task {:6} at {:5.1} s: {}", t.name, t.release, t.formula);
    }
    for r in &s.rules {
        println!(
            "rule {:6} when {{{}}} then {}",
            r.name,
            r.when.join(", "),
            r.then
        );
    }
}

fn backend(name: &str) -> Box<dyn Backend> {
    // `cpu|gpu|auto`, overridden by UMBRELLA_BACKEND; a missing GPU falls back to the CPU.
    match gpu_rollouts::select_backend(name) {
        Ok(selected) => {
            if let Some(note) = selected.note {
                eprintln!("{note}");
            }
            selected.backend
        }
        Err(e) => {
            eprintln!("warning: {e}; using the CPU backend");
            Box::new(CpuBackend)
        }
    }
}

fn options(scenario: &mut Scenario, args: &SearchArgs) -> Result<RunOptions> {
    if let Some(seed) = args.seed {
        scenario.params.seed = seed;
    }
    if let Some(b) = args.budget {
        scenario.params.budget = b;
    }
    if let Some(z) = args.samples {
        scenario.params.samples = z;
    }
    args.planner.apply_to_scene(scenario)?;
    let mut opts = RunOptions::for_scenario(scenario);
    opts.mcts.budget = Duration::from_secs_f64(scenario.params.budget);
    opts.mcts.max_iterations = (args.iterations > 0).then_some(args.iterations);
    args.planner.apply_to_options(&mut opts)?;
    opts.protocol = options::protocol(&args.protocol)?;
    Ok(opts)
}

fn plan(args: PlanArgs) -> Result<()> {
    let mut scenario = load_scene(&args.search.scene)?;
    let opts = options(&mut scenario, &args.search)?;
    let backend = backend(&args.search.backend);
    let (out, predictor_note) = predict_cmd::initial_plan(
        &scenario,
        backend.as_ref(),
        &opts,
        args.search.predictor.as_deref(),
    )?;
    if args.search.json {
        println!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        println!(
            "initial plan for {}: η = {:.1} s (CVaR_{} of the average makespan), mean {:.1} s",
            scenario.name, out.eta, scenario.params.alpha, out.mean
        );
        println!(
            "{} nodes, {} simulations, first solution after {:.3} s, last improvement at {:.3} s",
            out.nodes, out.simulations, out.first_solution_s, out.last_improvement_s
        );
        for r in &out.robots {
            let steps: Vec<String> = r
                .steps
                .iter()
                .map(|s| format!("{:.0}s {}@{}", s.time, s.action, s.target))
                .collect();
            println!(
                "  {:4} {}",
                r.robot,
                if steps.is_empty() {
                    "(idle)".into()
                } else {
                    steps.join(" → ")
                }
            );
        }
    }
    predict_cmd::say(&predictor_note, args.search.json);
    Ok(())
}

fn parse_failures(scenario: &Scenario, specs: &[String]) -> Result<Vec<(usize, f64)>> {
    specs
        .iter()
        .map(|s| {
            let (robot, at) = s
                .split_once('@')
                .ok_or_else(|| anyhow!("--fail {s}: expected ROBOT@TIME, e.g. Gf2@40"))?;
            let n = scenario
                .robot_index(robot)
                .ok_or_else(|| anyhow!("--fail {s}: no robot named `{robot}`"))?;
            let t: f64 = at
                .parse()
                .with_context(|| format!("--fail {s}: bad time `{at}`"))?;
            Ok((n, t))
        })
        .collect()
}

fn apply_priorities(scenario: &mut Scenario, specs: &[String]) -> Result<bool> {
    for s in specs {
        let (task, w) = s
            .split_once('=')
            .ok_or_else(|| anyhow!("--priority {s}: expected TASK=WEIGHT, e.g. mf-a=0.3"))?;
        let w: f64 = w
            .parse()
            .with_context(|| format!("--priority {s}: bad weight"))?;
        if !(w > 0.0) {
            bail!("--priority {s}: the weight must be positive");
        }
        let mut found = false;
        for t in scenario.tasks.iter_mut().filter(|t| t.name == task) {
            t.priority = w;
            found = true;
        }
        for r in scenario.rules.iter_mut().filter(|r| r.name == task) {
            r.priority = w;
            found = true;
        }
        if !found {
            bail!("--priority {s}: no task or rule named `{task}`");
        }
    }
    Ok(!specs.is_empty())
}

fn run(args: RunArgs) -> Result<()> {
    let mut scenario = load_scene(&args.search.scene)?;
    let mut opts = options(&mut scenario, &args.search)?;
    let failures = parse_failures(&scenario, &args.fail)?;
    opts.weighted = apply_priorities(&mut scenario, &args.priority)?;
    opts.max_time = args.max_time;
    let backend = backend(&args.search.backend);
    let steps = (args.max_time / scenario.params.dt) as usize
        + planner::online::horizon_steps(&scenario)
        + 2;
    if !(args.world_speed > 0.0 && args.world_speed.is_finite()) {
        bail!(
            "--world-speed {}: expected a positive factor",
            args.world_speed
        );
    }
    pace::validate(args.pace).map_err(|e| anyhow!(e))?;
    let world = SimWorld::with_speed_factor(
        &scenario,
        scenario.params.seed,
        steps,
        failures,
        args.world_speed,
    );
    let world = pace::Paced::new(world, args.pace);
    let metadata = replay_cmd::run_metadata(&args.search.scene, &scenario, &opts)?;
    let world = bag_cmd::recording_link(world, args.bag.as_deref(), &scenario, &metadata)?;
    let (mut planner, predictor_note) = predict_cmd::online_planner_noted(
        &scenario,
        backend.as_ref(),
        opts,
        args.search.predictor.as_deref(),
    )?;

    let bar = loop_cmd::loop_progress_bar(args.search.json, loop_cmd::RUN_BAR)?;
    let (report, world, stats) = loop_cmd::run_recorded(
        &mut planner,
        world,
        &args.out,
        &scenario,
        &metadata,
        &bar,
        |p| format!("{:5.0} s, η* = {:.1} s", p.time, p.eta),
    )?;
    let bag = bag_cmd::finish_recording(world)?;
    let (mut summary, gantt_path) =
        report_cmd::write_outputs(&scenario, &report, &args.out, &stats)?;
    if let Some(bag) = &bag {
        summary["bag"] = serde_json::to_value(bag)?;
        loop_cmd::write_summary(&args.out, &summary)?;
        if !args.search.json {
            println!("ROS bag: {} ({} messages)", bag.path, bag.messages);
        }
    }
    loop_cmd::print_outcome(args.search.json, &summary, &report, &gantt_path, || {
        println!(
            "Recording: {} ({} messages; open in Foxglove, replay with `umbrella replay`); \
             trajectories: {}",
            stats.path,
            stats.total,
            args.out.join("trajectories.svg").display()
        );
    })?;
    predict_cmd::say(&predictor_note, args.search.json);
    Ok(())
}

fn summary_json(report: &RunReport, gantt: &std::path::Path) -> serde_json::Value {
    serde_json::json!({
        "scene": report.scene,
        "average_makespan": report.average_makespan,
        "task_average_makespan": report.task_average_makespan,
        "subtasks_completed": report.subtasks_completed,
        "subtasks_total": report.subtasks_total,
        "trace_accepted": report.trace_accepted,
        "end_time": report.end_time,
        "replans": report.replans,
        "completion_times": report.completion_times,
        "executed": report.executed,
        "failures": report.failures,
        "coverage": report.coverage,
        "joint_coverage": report.joint_coverage,
        "adaptive_delta": report.adaptive_delta,
        "gantt": gantt.display().to_string(),
    })
}

fn print_report(report: &RunReport, gantt: &std::path::Path) {
    println!(
        "{}: {}/{} subtasks done by t = {:.0} s, average makespan {:.1} s over subtasks \
         ({:.1} s over tasks), trace {}",
        report.scene,
        report.subtasks_completed,
        report.subtasks_total,
        report.end_time,
        report.average_makespan,
        report.task_average_makespan,
        if report.trace_accepted {
            "accepted"
        } else {
            "REJECTED"
        }
    );
    for r in &report.replans {
        let current = if r.eta_current.is_finite() {
            format!("current {:.1} s", r.eta_current)
        } else {
            "no current plan".to_string()
        };
        println!(
            "  replan at {:5.0} s ({:?}): {} nodes, η new {:.1} s vs {current} → {}",
            r.time,
            r.reason,
            r.nodes,
            r.eta_new,
            if r.adopted {
                "adopted"
            } else {
                "kept current plan"
            }
        );
    }
    let width = report
        .completion_times
        .keys()
        .map(String::len)
        .max()
        .unwrap_or(0);
    for (task, t) in &report.completion_times {
        println!("  task {task:width$} done at {t:6.1} s");
    }
    for (name, t) in &report.failures {
        println!("  robot {name} failed at {t:.0} s");
    }
    println!("Gantt chart: {}", gantt.display());
}
