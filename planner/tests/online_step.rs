//! The online loop as a pure step: scripted observations go in, commands and events come
//! out, with no link at all. The trackers' poses arrive only at t = 15 s on the lab scene:
//! until then planning is infeasible, the robots are held (every command `Idle`) and one
//! `Holding` event says why; at 15 s planning resumes and robots are sent toward subtasks.

use gpu_rollouts::CpuBackend;
use planner::online::{
    Command, Observation, OnlinePlanner, PlanningFailure, RunOptions, StepEvent, StepOutput,
};
use planner::predict::ConstantVelocity;
use planner::scene::Scenario;

/// The observation at `t`: every target at its start, every robot at its initial position
/// except the trackers before 15 s.
fn observation(s: &Scenario, trackers: &[usize], t: f64) -> Observation {
    Observation {
        robots: (0..s.robots.len())
            .map(|n| (!trackers.contains(&n) || t >= 15.0).then_some(s.robots[n].initial))
            .collect(),
        targets: s.targets.iter().map(|m| Some(m.motion.start())).collect(),
        ..Observation::default()
    }
}

#[test]
fn step_holds_while_trackers_are_unobserved_and_resumes_with_commands() {
    let s = Scenario::load("lab").expect("lab scene");
    let mut opts = RunOptions::for_scenario(&s);
    opts.mcts.max_iterations = Some(30);
    opts.calibration_size = 100;
    opts.max_time = 200.0;
    opts.on_planning_failure = PlanningFailure::Hold;
    let mut planner =
        OnlinePlanner::with_predictor(&s, &CpuBackend, Box::new(ConstantVelocity::default()), opts)
            .expect("planner");
    let trackers: Vec<usize> = ["Ut1", "Ut2"]
        .iter()
        .map(|r| s.robot_index(r).unwrap())
        .collect();
    let dt = s.params.dt;
    let steps: Vec<(f64, StepOutput)> = (0..=32)
        .map(|k| {
            let t = k as f64 * dt;
            let out = planner
                .step(t, &observation(&s, &trackers, t))
                .expect("a held step never fails");
            assert_eq!(out.commands.len(), s.robots.len());
            (t, out)
        })
        .collect();

    let holding: Vec<(f64, &str)> = steps
        .iter()
        .flat_map(|(_, out)| &out.events)
        .filter_map(|e| match e {
            StepEvent::Holding { time, reason } => Some((*time, reason.as_str())),
            _ => None,
        })
        .collect();
    assert_eq!(holding.len(), 1, "reported once: {holding:?}");
    assert_eq!(holding[0].0, 0.0);
    assert!(
        holding[0].1.contains("Ut1") && holding[0].1.contains("not observed"),
        "{}",
        holding[0].1
    );
    for (t, out) in steps.iter().filter(|(t, _)| *t < 15.0) {
        assert!(
            out.commands.iter().all(|c| *c == Command::Idle),
            "held at {t}: {:?}",
            out.commands
        );
        assert!(out.progress.holding.is_some(), "held at {t}");
        assert!(
            !out.events
                .iter()
                .any(|e| matches!(e, StepEvent::Resumed { .. })),
            "{t}"
        );
    }

    let (_, resumed) = steps
        .iter()
        .find(|(t, _)| *t == 15.0)
        .expect("step at 15 s");
    let at = |want: fn(&StepEvent) -> bool| resumed.events.iter().position(want);
    let replanned = at(|e| matches!(e, StepEvent::Replanned { .. })).expect("replanned at 15 s");
    let back = at(|e| matches!(e, StepEvent::Resumed { .. })).expect("resumed at 15 s");
    assert!(replanned < back, "{:?}", resumed.events);
    assert!(matches!(
        resumed.events[back],
        StepEvent::Resumed { time, held_for } if time == 15.0 && held_for == 15.0
    ));
    assert!(resumed.progress.holding.is_none());
    // Robots are sent toward subtasks, each toward its subtask's target.
    let sent: Vec<(usize, usize)> = resumed
        .commands
        .iter()
        .filter_map(|c| match c {
            Command::GoTo { target, subtask } | Command::Wait { target, subtask } => {
                Some((*target, *subtask))
            }
            _ => None,
        })
        .collect();
    assert!(!sent.is_empty(), "{:?}", resumed.commands);
    assert!(
        resumed
            .commands
            .iter()
            .any(|c| matches!(c, Command::GoTo { .. })),
        "{:?}",
        resumed.commands
    );
    for (target, subtask) in sent {
        assert_eq!(planner.mission.subtasks[subtask].target, target);
    }
    assert!(steps.iter().all(|(_, out)| !out.finished));
    let report = planner.report(16.0);
    assert_eq!(report.held.len(), 1, "{:?}", report.held);
    assert_eq!((report.held[0].from, report.held[0].seconds), (0.0, 15.0));
}

/// A scene task that no order reconciles with one already released (each forbids what the
/// other must do first) is rejected with the reason at its release; the step goes on and the
/// other tasks are planned.
#[test]
fn a_scene_task_that_conflicts_with_another_is_rejected_and_the_run_goes_on() {
    let mut s = Scenario::load("scene-1").expect("scene-1");
    for (name, formula) in [
        ("film-after-monitor", "(!film_a U monitor_a) & F film_a"),
        ("monitor-after-film", "(!monitor_a U film_a) & F monitor_a"),
    ] {
        s.tasks.push(planner::scene::TaskSpec {
            name: name.to_string(),
            formula: formula.to_string(),
            release: 0.0,
            priority: 1.0,
        });
    }
    let mut opts = RunOptions::for_scenario(&s);
    opts.mcts.max_iterations = Some(10);
    opts.calibration_size = 60;
    let mut planner =
        OnlinePlanner::with_predictor(&s, &CpuBackend, Box::new(ConstantVelocity::default()), opts)
            .expect("planner");
    let out = planner
        .step(0.0, &observation(&s, &[], 0.0))
        .expect("a refused task does not fail the step");
    let rejected: Vec<(&str, &str)> = out
        .events
        .iter()
        .filter_map(|e| match e {
            StepEvent::Rejected { task, error, .. } => Some((task.as_str(), error.as_str())),
            _ => None,
        })
        .collect();
    assert_eq!(rejected.len(), 1, "{rejected:?}");
    assert_eq!(rejected[0].0, "monitor-after-film");
    assert!(
        rejected[0].1.contains("`film-after-monitor`"),
        "{}",
        rejected[0].1
    );
    let released = out
        .events
        .iter()
        .filter(|e| matches!(e, StepEvent::Released { .. }))
        .count();
    let due = s.tasks.iter().filter(|t| t.release <= 0.0).count();
    assert_eq!(
        released,
        due - 1,
        "every task due at t = 0 but the refused one"
    );
    assert!(
        out.commands.iter().any(|c| *c != Command::Idle),
        "the other tasks are planned"
    );
}
