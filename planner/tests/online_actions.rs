//! Robots perform the action the group's matching gave them, not just any action they can do.

use gpu_rollouts::CpuBackend;
use planner::online::{Command, Link, LinkError, Observation, OnlinePlanner, RunOptions, SimWorld};
use planner::scene::Scenario;

/// Wraps the simulated world and records every `Perform` command.
struct Recording {
    world: SimWorld,
    performed: Vec<(usize, String)>,
    /// (time, subtask) → actions performed on it at that time.
    by_step: std::collections::BTreeMap<(u64, usize), Vec<String>>,
}

impl Link for Recording {
    fn dispatch(&mut self, time: f64, commands: &[Command]) -> Result<(), LinkError> {
        for (n, c) in commands.iter().enumerate() {
            if let Command::Perform {
                action, subtask, ..
            } = c
            {
                self.performed.push((n, action.clone()));
                self.by_step
                    .entry((time.to_bits(), *subtask))
                    .or_default()
                    .push(action.clone());
            }
        }
        self.world.dispatch(time, commands)
    }

    fn observe(&mut self, time: f64) -> Result<Observation, LinkError> {
        self.world.observe(time)
    }
}

#[test]
fn mixed_collaborations_dispatch_the_matched_actions() {
    // "survey" needs a scout and a tracker. A tracking UAV can do both, an interceptor only
    // scouts, so a {Ut, Ui} team must be Ut → track, Ui → scout.
    let src = planner::scene::builtin_source("lab").expect("lab scene");
    let src = src
        .replace(
            "name = \"scout\"\nactions = [\"scout\"]",
            "name = \"survey\"\nactions = [\"scout\", \"track\"]",
        )
        .replace("scout_s", "survey_s");
    let mut scenario = Scenario::from_toml_str(&src, "lab-survey").expect("valid scene");
    scenario.params.budget = 5.0;
    let mut opts = RunOptions::for_scenario(&scenario);
    opts.mcts.max_iterations = Some(20);
    opts.calibration_size = 100;
    let steps = 2000;
    let mut link = Recording {
        world: SimWorld::new(&scenario, 1, steps, Vec::new()),
        performed: Vec::new(),
        by_step: Default::default(),
    };
    let mut planner = OnlinePlanner::new(&scenario, &CpuBackend, opts).expect("planner");
    let report = planner.run(&mut link, &mut |_| {}).expect("run");
    assert!(report.trace_accepted, "{report:?}");
    assert!(!link.performed.is_empty());
    for (n, action) in &link.performed {
        assert!(
            scenario.can_do(*n, action),
            "{} cannot {action}",
            scenario.robots[*n].name
        );
        if scenario.robot_type(*n).name == "Ui" {
            assert_ne!(action, "track");
        }
    }
    // Every survey step is performed by one scout and one tracker.
    let mut surveys = 0;
    for ((_, subtask), actions) in &link.by_step {
        if planner.mission.subtasks[*subtask]
            .proposition
            .starts_with("survey")
        {
            let mut a = actions.clone();
            a.sort();
            assert_eq!(a, vec!["scout".to_string(), "track".to_string()]);
            surveys += 1;
        }
    }
    assert!(surveys > 0, "surveys were performed");
}
