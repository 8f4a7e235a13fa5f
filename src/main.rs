//! The `umbrella` command-line interface: `main` and the dispatch to one module per command.
//! No planning logic lives here.
//!
//! Layering (no module points up): each `*_cmd` uses only [`options`] (argument types and
//! their resolution, the recorded run configuration) and [`session`] (building the planner,
//! run metadata, the recorded loop, outputs, Ctrl-C); `session` uses `options`.

mod bench_cmd;
mod experiment_cmd;
mod lcm_cmd;
mod ltl_cmd;
mod options;
mod predict_cmd;
mod replay_cmd;
mod report_cmd;
mod ros1_cmd;
mod run_cmd;
mod scene_cmd;
mod session;

use clap::{Parser, Subcommand};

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
        action: scene_cmd::SceneCmd,
    },
    /// Inspect and check task formulas.
    Ltl {
        #[command(subcommand)]
        action: ltl_cmd::LtlCmd,
    },
    /// Plan once at t = 0 and print the plan.
    Plan(run_cmd::PlanArgs),
    /// Run the whole online mission in the simulated world (the default command).
    Run(run_cmd::RunArgs),
    /// Re-run the online loop from a recording's observations and check it takes the
    /// recorded decisions (CPU backend, recorded seed and options).
    Replay(replay_cmd::ReplayArgs),
    /// Regenerate the plots and summary of a run directory from its run.mcap.
    Report(report_cmd::ReportArgs),
    /// Compare CP-MCTS with the baselines (Table I).
    Compare(experiment_cmd::CompareArgs),
    /// Combine the parts of a sharded comparison (`compare --shard K/N --partial FILE`) into
    /// what the whole comparison prints.
    Merge(options::MergeArgs),
    /// Scalability study: solution times vs robots, tasks and targets (Table II).
    Scale(experiment_cmd::ScaleArgs),
    /// Convergence of the t = 0 search for several ε, with and without ζ (Fig. 3).
    Convergence(experiment_cmd::ConvergenceArgs),
    /// Run the online loop live against a robot bus (mocap in, robot actions out).
    Bridge {
        #[command(subcommand)]
        bus: BridgeCmd,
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

/// The buses the planner can sit on.
#[derive(Subcommand)]
enum BridgeCmd {
    /// LCM: mocap frames in (Drake's optitrack_frame_t or umbrella.body_pose_t), per-robot
    /// dispatches out, the task API (submit/cancel/query) and planner status on the bus.
    Lcm(lcm_cmd::LcmArgs),
    /// ROS 1: a native node (no ROS installation needed): mocap PoseStamped/Odometry in, per-robot
    /// move_base_simple/goal and umbrella_msgs/Dispatch out, the task API as services
    /// (~submit_task, ~cancel_task, ~list_tasks), latched plan/events/markers, /diagnostics.
    Ros1(ros1_cmd::Ros1Args),
}

fn main() {
    let cli = Cli::parse();
    let result = match cli.command {
        None => match Cli::try_parse_from(["umbrella", "run"]).map(|c| c.command) {
            // `umbrella` alone is `umbrella run` with the defaults.
            Ok(Some(Command::Run(args))) => run_cmd::run(args),
            _ => unreachable!("`umbrella run` always parses"),
        },
        Some(Command::Scene { action }) => scene_cmd::run(action),
        Some(Command::Ltl { action }) => ltl_cmd::run(action),
        Some(Command::Plan(args)) => run_cmd::plan(args),
        Some(Command::Run(args)) => run_cmd::run(args),
        Some(Command::Replay(args)) => replay_cmd::run(args),
        Some(Command::Report(args)) => report_cmd::run(args),
        Some(Command::Compare(args)) => experiment_cmd::compare(args),
        Some(Command::Merge(args)) => match session::parts::kind(&args.parts[0]) {
            Ok(kind) if kind == "quality" => bench_cmd::merge_quality(args),
            Ok(kind) if kind == "scale" => experiment_cmd::merge_scale(args),
            Ok(_) => experiment_cmd::merge_compare(args),
            Err(e) => Err(e),
        },
        Some(Command::Scale(args)) => experiment_cmd::scale(args),
        Some(Command::Convergence(args)) => experiment_cmd::convergence(args),
        Some(Command::Bridge {
            bus: BridgeCmd::Lcm(args),
        }) => lcm_cmd::run(args),
        Some(Command::Bridge {
            bus: BridgeCmd::Ros1(args),
        }) => ros1_cmd::run(args),
        Some(Command::Predict { action }) => predict_cmd::run(action),
        Some(Command::Bench { action }) => bench_cmd::run(action),
    };
    if let Err(e) = result {
        eprintln!("error: {}", format!("{e:#}").replace('\n', " "));
        std::process::exit(session::exit::exit_code(&e));
    }
}
