//! Baselines: plans respect the poset; branch and bound and the MILP find the brute-force
//! optimum on a tiny instance.

use std::time::Duration;

use gpu_rollouts::sim::{average_makespan, nominal_schedule};
use gpu_rollouts::{
    Assignment, CpuBackend, ObstacleMap, Problem, RobotState, SubtaskSpec, TargetTrack,
};
use planner::baselines::{self, SearchMethod};
use planner::mcts::MctsParams;
use planner::online::{OnlinePlanner, RunOptions, SimWorld};
use planner::predict::Frozen;
use planner::scene::Scenario;

fn params(iterations: usize) -> MctsParams {
    MctsParams {
        budget: Duration::from_secs(20),
        max_iterations: Some(iterations),
        ..MctsParams::default()
    }
}

fn methods() -> Vec<SearchMethod> {
    let mut m = vec![SearchMethod::CpMcts, SearchMethod::BranchAndBound];
    if cfg!(feature = "milp") {
        m.push(SearchMethod::Milp);
    }
    m
}

#[test]
fn every_baseline_plan_respects_the_poset() {
    for scene in ["lab", "city"] {
        let scenario = Scenario::load(scene).expect("embedded scene");
        let mut opts = RunOptions::for_scenario(&scenario);
        opts.use_regions = false;
        opts.calibration_size = 50;
        let mut link = SimWorld::new(&scenario, 1, scenario.horizon_steps() + 1, Vec::new());
        let mut planner =
            OnlinePlanner::with_predictor(&scenario, &CpuBackend, Box::new(Frozen), opts)
                .expect("planner");
        let pp = planner.initial_problem(&mut link).expect("problem");
        for method in methods() {
            let mut p = params(30);
            p.budget = Duration::from_secs(5);
            let r =
                baselines::search(method, &pp.problem, &pp.vstar, &CpuBackend, &p).expect("a plan");
            let mut seen = 0u64;
            for a in &r.best {
                assert_eq!(
                    seen & (1 << a.subtask),
                    0,
                    "{scene}/{method:?}: subtask twice"
                );
                assert_eq!(
                    pp.problem.subtasks[a.subtask as usize].predecessors & !seen,
                    0,
                    "{scene}/{method:?}: order"
                );
                seen |= 1 << a.subtask;
            }
            assert_eq!(
                seen.count_ones() as usize,
                pp.problem.subtasks.len(),
                "{scene}/{method:?}: complete"
            );
            assert!(
                planner::plan::respects_poset(&pp, &r),
                "{scene}/{method:?}: schedule breaks ≼ or ≠"
            );
            assert!(r.eta.is_finite());
        }
    }
}

/// Three subtasks (the second after the first and mutually exclusive with it), three robots,
/// static targets, fine time steps so the discrete simulation matches continuous times.
fn tiny() -> Problem {
    let steps = 12_000;
    let at = |x: f32, y: f32| TargetTrack {
        path: vec![[x, y]; steps],
        radius: vec![0.0; steps],
        max_speed: 0.0,
    };
    let robot = |x: f32, y: f32, speed: f32| RobotState {
        speed,
        ground: false,
        position: [x, y],
        free_at: 0.0,
    };
    let spec =
        |target: u32, duration: f32, preds: u64, excl: u64, groups: (u32, u32)| SubtaskSpec {
            target,
            duration,
            weight: 1.0,
            earliest_start: 0.0,
            predecessors: preds,
            exclusive: excl,
            group_start: groups.0,
            group_count: groups.1,
        };
    Problem {
        t0: 0.0,
        dt: 0.01,
        proximity: 0.5,
        robots: vec![
            robot(0.0, 0.0, 1.0),
            robot(20.0, 0.0, 2.0),
            robot(0.0, 15.0, 1.5),
        ],
        // Subtask 0 needs two robots (any pair); 1 and 2 are solo jobs (any robot).
        subtasks: vec![
            spec(0, 4.0, 0, 0b010, (0, 3)),
            spec(1, 3.0, 0b001, 0b001, (3, 3)),
            spec(2, 5.0, 0, 0, (6, 3)),
        ],
        groups: vec![
            vec![0, 1],
            vec![0, 2],
            vec![1, 2],
            vec![0],
            vec![1],
            vec![2],
            vec![0],
            vec![1],
            vec![2],
        ],
        targets: vec![at(10.0, 0.0), at(10.0, 10.0), at(-5.0, 8.0)],
        obstacles: ObstacleMap::default(),
        sample_offsets: vec![[0.0, 0.0]; 3],
        samples: 1,
        alpha: 1.0,
        epsilon: 0.0,
        execution: gpu_rollouts::Execution::Rendezvous,
        plan_tracks: None,
        sensing_radius: 0.0,
        rollout: gpu_rollouts::RolloutOrder::Uniform,
        residual_paths: Vec::new(),
        sample_residuals: Vec::new(),
        tasks: Vec::new(),
    }
}

/// Brute force: every order compatible with precedence × every group choice.
fn brute_force(p: &Problem) -> f32 {
    fn go(p: &Problem, plan: &mut Vec<Assignment>, done: u64, best: &mut f32) {
        if plan.len() == p.subtasks.len() {
            *best = best.min(average_makespan(p, &nominal_schedule(p, plan)));
            return;
        }
        for (j, s) in p.subtasks.iter().enumerate() {
            if done & (1 << j) != 0 || s.predecessors & !done != 0 {
                continue;
            }
            for g in s.group_start..s.group_start + s.group_count {
                plan.push(Assignment {
                    subtask: j as u16,
                    group: g,
                });
                go(p, plan, done | (1 << j), best);
                plan.pop();
            }
        }
    }
    let mut best = f32::INFINITY;
    go(p, &mut Vec::new(), 0, &mut best);
    best
}

/// [`tiny`] with the per-task objective: subtasks 0 and 2 form one task (weight 2) and
/// subtask 1 another, not complete before 9 s.
fn tiny_per_task() -> Problem {
    let mut p = tiny();
    p.tasks = vec![
        gpu_rollouts::TaskTerm {
            weight: 2.0,
            floor: 0.0,
            subtasks: 0b101,
        },
        gpu_rollouts::TaskTerm {
            weight: 1.0,
            floor: 9.0,
            subtasks: 0b010,
        },
    ];
    p.validate().expect("valid");
    p
}

#[test]
fn branch_and_bound_finds_the_brute_force_optimum() {
    for p in [tiny(), tiny_per_task()] {
        let optimum = brute_force(&p);
        let mut params = params(100_000);
        params.max_iterations = None;
        let r = baselines::branch_and_bound(&p, &CpuBackend, &params).expect("plan");
        let value = average_makespan(&p, &nominal_schedule(&p, &r.best));
        assert!(
            (value - optimum).abs() < 1e-3,
            "BnB {value} vs brute force {optimum} (per task: {})",
            !p.tasks.is_empty()
        );
    }
}

#[cfg(feature = "milp")]
#[test]
fn milp_optimum_equals_brute_force_on_a_tiny_instance() {
    for p in [tiny(), tiny_per_task()] {
        let optimum = brute_force(&p);
        let r = baselines::search(SearchMethod::Milp, &p, &[0.0; 3], &CpuBackend, &params(1))
            .expect("MILP plan");
        let value = average_makespan(&p, &nominal_schedule(&p, &r.best));
        // The MILP works in continuous time, the simulation on a 0.01 s grid: allow a few
        // steps.
        assert!(
            (value - optimum).abs() < 0.05,
            "MILP {value} vs brute force {optimum} (per task: {})",
            !p.tasks.is_empty()
        );
    }
}

#[test]
fn the_per_task_optimum_differs_from_the_per_subtask_one() {
    // Not a tautology check of the test above: the per-task optimum is a different number,
    // so the per-task searches were tested on their own objective.
    assert_ne!(brute_force(&tiny()), brute_force(&tiny_per_task()));
}
