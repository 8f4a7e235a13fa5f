//! The degradation trigger of Alg. 2 fires when the current plan's own metric worsens, and only
//! then: η*_t and η* average over the same subtasks (those in progress as fixed terms), so a
//! subtask that starts on time moves nothing. Also: the event-only protocol never triggers on
//! degradation.

use gpu_rollouts::CpuBackend;
use planner::batch::Objective;
use planner::online::{
    OnlinePlanner, ReplanProtocol, ReplanReason, RunOptions, RunReport, SimWorld,
};
use planner::scene::Scenario;

/// Two UAVs and three static regions at very different distances: subtasks start at about
/// 4 s, 14 s and 89 s. Nothing is uncertain, so the plan's metric never worsens.
const STATIC_SCENE: &str = r#"
name = "trigger-static"
description = "Static regions at different distances."
[workspace]
min = [0.0, 0.0]
max = [1000.0, 200.0]
[params]
dt = 1.0
proximity = 10.0
horizon = 200.0
seed = 5
[[robot_types]]
name = "U"
max_speed = 10.0
mobility = "air"
actions = ["scout"]
[[robots]]
name = "U1"
type = "U"
position = [0.0, 100.0]
[[robots]]
name = "U2"
type = "U"
position = [0.0, 100.0]
[[targets]]
name = "near"
kind = "region"
mobility = "ground"
motion = { model = "static", position = [50.0, 100.0] }
[[targets]]
name = "mid"
kind = "region"
mobility = "ground"
motion = { model = "static", position = [150.0, 100.0] }
[[targets]]
name = "far"
kind = "region"
mobility = "ground"
motion = { model = "static", position = [900.0, 100.0] }
[[collaborations]]
name = "scout"
actions = ["scout"]
duration = 10.0
[[tasks]]
name = "t-near"
formula = "F scout_near"
[[tasks]]
name = "t-mid"
formula = "F scout_mid"
[[tasks]]
name = "t-far"
formula = "F scout_far"
"#;

/// One UAV chases a target that the world moves 2.5 times as fast as the scene's model says:
/// the plan made on the model keeps slipping, so its metric worsens step after step.
const RUNAWAY_SCENE: &str = r#"
name = "trigger-runaway"
description = "A target that runs away faster than modelled."
[workspace]
min = [0.0, 0.0]
max = [2000.0, 200.0]
[params]
dt = 1.0
proximity = 10.0
horizon = 200.0
seed = 5
[[robot_types]]
name = "U"
max_speed = 10.0
mobility = "air"
actions = ["film"]
[[robots]]
name = "U1"
type = "U"
position = [0.0, 100.0]
[[targets]]
name = "a"
kind = "antelope"
mobility = "air"
motion = { model = "piecewise", speed = 2.0, speed_spread = 0.05, waypoint_noise = 0.0, region_radius = 1.0, waypoints = [[300.0, 100.0], [1900.0, 100.0]] }
[[collaborations]]
name = "film"
actions = ["film"]
duration = 10.0
[[tasks]]
name = "f-a"
formula = "F film_a"
"#;

/// [`STATIC_SCENE`] with two of the regions in one task: under the per-task objective the
/// task is complete only when its far region is scouted, long after the near one.
fn two_region_task_scene() -> String {
    STATIC_SCENE
        .replace(
            "[[tasks]]\nname = \"t-near\"\nformula = \"F scout_near\"\n",
            "",
        )
        .replace(
            "name = \"t-far\"\nformula = \"F scout_far\"",
            "name = \"t-near-far\"\nformula = \"F scout_near & F scout_far\"",
        )
}

fn run(scene: &str, world_speed: f64, protocol: ReplanProtocol) -> RunReport {
    run_with(scene, world_speed, protocol, Objective::Subtasks)
}

fn run_with(
    scene: &str,
    world_speed: f64,
    protocol: ReplanProtocol,
    objective: Objective,
) -> RunReport {
    let s = Scenario::from_toml_str(scene, "<test>").expect("scene");
    let mut opts = RunOptions::for_scenario(&s);
    opts.objective = objective;
    opts.mcts.max_iterations = Some(20);
    opts.calibration_size = 100;
    opts.max_time = 400.0;
    opts.protocol = protocol;
    let steps = (opts.max_time / s.params.dt) as usize + s.horizon_steps() + 2;
    let mut world = SimWorld::with_speed_factor(&s, 11, steps, Vec::new(), world_speed);
    let mut planner = OnlinePlanner::new(&s, &CpuBackend, opts).expect("planner");
    let report = planner.run(&mut world, &mut |_| {}).expect("run");
    assert_eq!(
        report.subtasks_completed, report.subtasks_total,
        "{report:?}"
    );
    report
}

fn degradations(report: &RunReport) -> Vec<f64> {
    report
        .replans
        .iter()
        .filter(|r| r.reason == ReplanReason::Degradation)
        .map(|r| r.time)
        .collect()
}

#[test]
fn subtask_starts_do_not_trigger_replanning() {
    let report = run(STATIC_SCENE, 1.0, ReplanProtocol::Full);
    let starts: Vec<f64> = report.executed.iter().map(|e| e.start).collect();
    assert_eq!(starts.len(), 3, "{report:?}");
    assert!(
        degradations(&report).is_empty(),
        "the plan's metric never worsens in a world without uncertainty, yet the trigger fired \
         at {:?} (subtasks started at {starts:?})",
        degradations(&report)
    );
}

#[test]
fn under_the_per_task_objective_subtask_starts_and_ends_do_not_trigger_replanning() {
    let scene = two_region_task_scene();
    assert!(scene.contains("F scout_near & F scout_far") && !scene.contains("t-near\""));
    let report = run_with(&scene, 1.0, ReplanProtocol::Full, Objective::Tasks);
    let starts: Vec<f64> = report.executed.iter().map(|e| e.start).collect();
    assert_eq!(starts.len(), 3, "{report:?}");
    assert!(
        degradations(&report).is_empty(),
        "η*_t and η* average over the same tasks, yet the trigger fired at {:?} (subtasks \
         started at {starts:?})",
        degradations(&report)
    );
    // The per-task value of the initial plan is the mean of the two tasks' completions, the
    // last end of each task's subtasks.
    let initial = &report.replans[0];
    let end_of = |name: &str| {
        report
            .executed
            .iter()
            .filter(|e| e.task == name)
            .map(|e| e.end)
            .fold(0.0f64, f64::max)
    };
    let want = (end_of("t-mid") + end_of("t-near-far")) / 2.0;
    assert!(
        (initial.eta_new - want).abs() < 1.0,
        "η {} vs the executed per-task average {want}",
        initial.eta_new
    );
}

#[test]
fn a_plan_that_slips_triggers_replanning_unless_the_protocol_is_event_only() {
    let report = run(RUNAWAY_SCENE, 2.5, ReplanProtocol::Full);
    let fired = degradations(&report);
    let start = report.executed[0].start;
    assert!(
        fired.first().is_some_and(|&t| t < start),
        "the chase slips from the first seconds on, so the trigger fires before the film \
         starts at {start}: {fired:?}"
    );
    // Every degradation search compared against the slipping plan's η*_t, larger than the
    // η* the plan was adopted with.
    let initial = &report.replans[0];
    assert_eq!(initial.reason, ReplanReason::Initial);
    for r in report
        .replans
        .iter()
        .filter(|r| r.reason == ReplanReason::Degradation)
    {
        assert!(
            r.eta_current + r.time > initial.eta_new,
            "{r:?} vs {initial:?}"
        );
    }
    let quiet = run(RUNAWAY_SCENE, 2.5, ReplanProtocol::EventOnly);
    assert!(degradations(&quiet).is_empty(), "{:?}", quiet.replans);
    assert!(
        quiet
            .replans
            .iter()
            .all(|r| r.reason == ReplanReason::Initial),
        "{:?}",
        quiet.replans
    );
}
