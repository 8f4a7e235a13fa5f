//! `umbrella plan` (one search at t = 0) and `umbrella run` (the whole online mission in the
//! simulated world, recorded; the default command).

use std::path::PathBuf;

use anyhow::{Result, anyhow, bail};
use planner::online::{Paced, SimWorld};

use crate::options::recorded::{RecordedCommand, RunConfig};
use crate::options::{self, LiveViewArgs, SearchArgs};
use crate::session::{self, outputs, recorded_loop};

#[derive(clap::Args)]
pub(crate) struct PlanArgs {
    #[command(flatten)]
    pub search: SearchArgs,
}

#[derive(clap::Args)]
pub(crate) struct RunArgs {
    #[command(flatten)]
    pub search: SearchArgs,
    #[command(flatten)]
    pub live: LiveViewArgs,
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

/// Runs `umbrella plan`.
pub(crate) fn plan(args: PlanArgs) -> Result<()> {
    let mut scenario = options::load_scene(&args.search.scene)?;
    let opts = args.search.resolve(&mut scenario)?;
    let backend = options::backend(&args.search.backend);
    let (out, predictor_note) = session::initial_plan(
        &scenario,
        backend.as_ref(),
        &opts,
        args.search.predictor.as_deref(),
        args.search.weights.as_deref(),
    )?;
    if args.search.json {
        println!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        println!(
            "initial plan for {}: η = {:.1} s (CVaR_{} of the average makespan), mean {:.1} s",
            scenario.name, out.eta, scenario.params.alpha, out.mean
        );
        println!(
            "{} nodes, {} simulations ({} by the polish, which improved the plan {} times), first solution after {:.3} s, last improvement at {:.3} s",
            out.nodes,
            out.simulations,
            out.polish_simulations,
            out.polish_improvements,
            out.first_solution_s,
            out.last_improvement_s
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
    session::say(&predictor_note, args.search.json);
    Ok(())
}

/// Runs `umbrella run`.
pub(crate) fn run(args: RunArgs) -> Result<()> {
    let mut scenario = options::load_scene(&args.search.scene)?;
    let mut opts = args.search.resolve(&mut scenario)?;
    let failures = options::parse_failures(&scenario, &args.fail)?;
    let priorities = options::parse_priorities(&args.priority)?;
    opts.weighted = options::apply_priorities(&mut scenario, &priorities)?;
    opts.max_time = args.max_time;
    // The simulated world behaves as a live bridge: an infeasible moment holds the robots and
    // planning is retried every step (the report lists each hold), it never ends the run.
    opts.on_planning_failure = planner::online::PlanningFailure::Hold;
    let backend = options::backend(&args.search.backend);
    session::pin_leaf_batch(&mut opts, backend.as_ref());
    let steps = opts
        .world_steps(scenario.params.dt, scenario.horizon_steps())
        .map_err(|e| anyhow::anyhow!("--{e}"))?;
    if !(args.world_speed > 0.0 && args.world_speed.is_finite()) {
        bail!(
            "--world-speed {}: expected a positive factor",
            args.world_speed
        );
    }
    let command = RecordedCommand::Run {
        failures: failures
            .iter()
            .map(|&(n, t)| (scenario.robots[n].name.clone(), t))
            .collect(),
    };
    let world = SimWorld::with_speed_factor(
        &scenario,
        scenario.params.seed,
        steps,
        failures,
        args.world_speed,
    )
    .with_execution(opts.execution);
    let world = Paced::new(world, args.pace).map_err(|e| anyhow!("--{e}"))?;
    let config = RunConfig::new(command, &scenario, &args.search, priorities, &opts);
    let metadata = session::run_metadata(
        &options::scene_source(&args.search.scene)?,
        &session::argv(),
        &scenario,
        &config,
    )?;
    let world = recorded_loop::recording_link(world, args.bag.as_deref(), &scenario, &metadata)?;
    let (mut planner, predictor_note) = session::online_planner(
        &scenario,
        backend.as_ref(),
        opts,
        args.search.predictor.as_deref(),
        args.search.weights.as_deref(),
    )?;

    let bar = recorded_loop::loop_progress_bar(args.search.json, recorded_loop::RUN_BAR)?;
    let (report, world, stats) = recorded_loop::run_recorded(
        &mut planner,
        world,
        &scenario,
        recorded_loop::RecordTo {
            dir: &args.out,
            metadata: &metadata,
            foxglove: args.live.foxglove.as_deref(),
        },
        &bar,
        |p| format!("{:5.0} s, η* = {:.1} s", p.time, p.eta),
    )?;
    let bag = recorded_loop::finish_recording(world)?;
    let (mut summary, gantt_path) = outputs::write_outputs(&scenario, &report, &args.out, &stats)?;
    if let Some(bag) = &bag {
        summary["bag"] = serde_json::to_value(bag)?;
        outputs::write_summary(&args.out, &summary)?;
        if !args.search.json {
            println!("ROS bag: {} ({} messages)", bag.path, bag.messages);
        }
    }
    outputs::print_outcome(args.search.json, &summary, &report, &gantt_path, || {
        println!(
            "Recording: {} ({} messages; open in Foxglove, replay with `umbrella replay`); \
             trajectories: {}",
            stats.path,
            stats.total,
            args.out.join("trajectories.svg").display()
        );
    })?;
    session::say(&predictor_note, args.search.json);
    Ok(())
}
