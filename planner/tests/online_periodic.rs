//! Ours-P10 replans only on its 10 s grid: a robot failure between two ticks waits for the
//! next one, while the event-triggered loop replans at the failure itself.

use gpu_rollouts::CpuBackend;
use planner::online::{OnlinePlanner, ReplanReason, RunOptions, RunReport, SimWorld};
use planner::scene::Scenario;

fn run(s: &Scenario, periodic: Option<f64>) -> RunReport {
    let mut opts = RunOptions::for_scenario(s);
    opts.mcts.max_iterations = Some(30);
    opts.calibration_size = 100;
    opts.periodic = periodic;
    let steps = (opts.max_time / s.params.dt) as usize + s.horizon_steps() + 2;
    let gf4 = s.robot_index("Gf4").expect("scene-1 has Gf4");
    let mut world = SimWorld::new(s, 3, steps, vec![(gf4, 57.0)]);
    let mut planner = OnlinePlanner::new(s, &CpuBackend, opts).expect("planner");
    planner.run(&mut world, &mut |_| {}).expect("run")
}

#[test]
fn periodic_replanning_defers_events_to_its_grid() {
    let s = Scenario::load("scene-1").unwrap();
    let triggered = run(&s, None);
    assert!(
        triggered
            .replans
            .iter()
            .any(|r| r.reason == ReplanReason::RobotFailure && r.time == 57.0),
        "{:?}",
        triggered.replans
    );
    let periodic = run(&s, Some(10.0));
    assert!(periodic.trace_accepted, "{periodic:?}");
    assert_eq!(periodic.subtasks_completed, periodic.subtasks_total);
    for r in &periodic.replans {
        assert!(
            matches!(r.reason, ReplanReason::Initial | ReplanReason::Periodic),
            "{r:?}"
        );
        assert_eq!(r.time % 10.0, 0.0, "{r:?}");
    }
    // The failure at 57 s is planned for at 60 s.
    assert!(periodic.replans.iter().any(|r| r.time == 60.0));
}
