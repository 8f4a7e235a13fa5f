//! The simulated world and Eval execute a plan alike: on generated scenes, with the world's
//! true paths as the forecast (so the world is deterministic and Eval's one sample is it),
//! every robot's arrival and every subtask's start and end in `SimWorld`, judged step by step
//! by `planner::judge`, are within one time step of what `gpu_rollouts::sim` computes, for
//! every execution model the world can perform.

use gpu_rollouts::sim::{self, SimState};
use gpu_rollouts::{CpuBackend, Execution, PlanRequest, Problem, Sample, TargetTrack};
use nalgebra::Point2;
use planner::batch::PlanningProblem;
use planner::judge::judge_plan;
use planner::online::{OnlinePlanner, RunOptions, SimWorld};
use planner::predict::ConstantVelocity;
use planner::scene::{GeneratorParams, Scenario, generate};

fn scene(seed: u64) -> Scenario {
    generate(&GeneratorParams {
        seed,
        ..GeneratorParams::default()
    })
    .expect("generates")
    .scenario
}

/// The t = 0 problem of `scenario` in world `truth`.
fn t0_problem(scenario: &Scenario, truth: &[Vec<Point2<f64>>]) -> PlanningProblem {
    let mut opts = RunOptions::for_scenario(scenario);
    opts.use_regions = false;
    let mut world = SimWorld::with_truth(scenario, truth.to_vec(), Vec::new());
    OnlinePlanner::with_predictor(
        scenario,
        &CpuBackend,
        Box::new(ConstantVelocity::default()),
        opts,
    )
    .expect("planner")
    .initial_problem(&mut world)
    .expect("problem")
}

/// `problem` with the true paths as its targets: Eval's world is the judged one.
fn on_truth(problem: &Problem, truth: &[Vec<Point2<f64>>], execution: Execution) -> Problem {
    let mut world = problem.clone();
    let dt = problem.dt;
    world.targets = truth
        .iter()
        .map(|tr| TargetTrack::known(tr.iter().map(|p| [p.x as f32, p.y as f32]).collect(), dt))
        .collect();
    world.execution = execution;
    world.samples = 1;
    world.sample_offsets = vec![[0.0, 0.0]; world.targets.len()];
    world.residual_paths.clear();
    world.sample_residuals.clear();
    world
}

#[test]
fn the_world_and_eval_agree_on_every_arrival_start_and_end() {
    let mut checked = 0;
    for seed in [11u64, 12, 13] {
        let scenario = scene(seed);
        let dt = scenario.params.dt;
        let steps = 600;
        let truth = SimWorld::new(&scenario, seed, steps, Vec::new())
            .truth()
            .to_vec();
        let pp = t0_problem(&scenario, &truth);
        let plan = sim::rollout(
            &pp.problem,
            &PlanRequest {
                assigned: Vec::new(),
                seed: seed as u32,
            },
        );
        assert_eq!(plan.len(), pp.problem.subtasks.len(), "complete plan");
        for execution in [Execution::Pursuit, Execution::Intercept] {
            let eval = on_truth(&pp.problem, &truth, execution);
            // Eval's side: each robot's arrival as `schedule` computes it, then the step.
            let mut state = SimState::initial(&eval);
            let mut expected_arrivals = Vec::new();
            for &a in &plan {
                let m = eval.subtasks[a.subtask as usize].target as usize;
                expected_arrivals.push(
                    eval.group_members(a.group)
                        .map(|n| {
                            sim::executed_arrival(
                                &eval,
                                n,
                                state.position[n],
                                state.free_at[n],
                                m,
                                Sample::NONE,
                            )
                        })
                        .collect::<Vec<f32>>(),
                );
                sim::apply_executed(&eval, &mut state, a, &|_| Sample::NONE);
            }
            // The world's side.
            let mut world = SimWorld::with_truth(&scenario, truth.clone(), Vec::new())
                .with_execution(execution);
            let judged = judge_plan(&pp, &plan, &mut world, dt, steps - 1).expect("judged");
            let mut worst = 0.0f64;
            let mut within = |what: String, world: Option<f64>, eval: f32| {
                let world = world.unwrap_or_else(|| panic!("{what}: never in the world"));
                worst = worst.max((world - eval as f64).abs());
                assert!(
                    (world - eval as f64).abs() <= dt + 1e-6,
                    "scene {seed}, {execution:?}, {what}: world {world} vs Eval {eval}"
                );
            };
            for (i, a) in plan.iter().enumerate() {
                for (slot, &t) in expected_arrivals[i].iter().enumerate() {
                    within(
                        format!("assignment {i} robot {slot} arrival"),
                        judged.arrivals[i][slot],
                        t,
                    );
                }
                let j = a.subtask as usize;
                within(
                    format!("subtask {j} start"),
                    judged.start[j],
                    state.start[j],
                );
                within(format!("subtask {j} end"), judged.end[j], state.end[j]);
                checked += 1;
            }
            eprintln!(
                "scene {seed}, {execution:?}: {} subtasks, worst difference {worst} s",
                plan.len()
            );
            let value = sim::average_makespan(&eval, &state) as f64;
            let judged_value = judged.average_makespan.expect("every subtask ended");
            assert!(
                (judged_value - value).abs() <= dt,
                "{judged_value} vs {value}"
            );
        }
    }
    assert!(checked >= 30, "only {checked} subtasks checked");
}
