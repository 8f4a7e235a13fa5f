//! `compare --mode t0` judges each method's t = 0 plan in the simulated world, open loop, in
//! worlds that continue the planning world: every target seen at t = 0 starts where it was
//! seen, and goes on by a fresh draw of its motion model.

use std::sync::atomic::AtomicBool;

use gpu_rollouts::{CpuBackend, Execution};
use planner::baselines::Method;
use planner::experiments::{
    CompareOptions, Mode, ProtocolChoice, Shard, WorldShift, compare_values, judge_t0_plan,
    sample_world_after, search_options, t0_outcome, world_steps,
};
use planner::predict::world_trajectories;
use planner::scene::{GeneratorParams, Scenario, generate};

fn scene() -> Scenario {
    generate(&GeneratorParams {
        seed: 2101,
        ..GeneratorParams::default()
    })
    .expect("generates")
    .scenario
}

fn options(scenario: &Scenario, execution: Execution) -> CompareOptions {
    let mut run = search_options(scenario, 5.0, Some(40));
    run.execution = execution;
    run.calibration_size = 200;
    CompareOptions {
        methods: vec![Method::Ntp],
        samples: 4,
        mode: Mode::T0,
        seed: 7,
        run,
        protocol: ProtocolChoice::default(),
        predictor: None,
        shard: Shard::WHOLE,
        weights: None,
        world: WorldShift::NONE,
    }
}

#[test]
fn evaluation_worlds_continue_the_planning_world_observed_at_t0() {
    let scenario = scene();
    let opts = options(&scenario, Execution::Pursuit);
    let steps = world_steps(&scenario, &opts.run);
    let planning = world_trajectories(&scenario, opts.seed, steps);
    let worlds: Vec<_> = (0..3)
        .map(|i| sample_world_after(&scenario, WorldShift::NONE, &planning, opts.seed, i, steps))
        .collect();
    let mut moving = 0;
    for (m, target) in scenario.targets.iter().enumerate() {
        for w in &worlds {
            if target.appears_at <= 0.0 {
                assert_eq!(
                    w[m][0], planning[m][0],
                    "target {m} starts where it was seen"
                );
            }
        }
        // What a moving target does next is drawn afresh per world.
        if worlds[0][m] != worlds[1][m] {
            moving += 1;
        }
    }
    assert!(moving > 0, "no target's future differs between worlds");
}

#[test]
fn t0_plans_are_scored_by_executing_them_in_the_world() {
    let scenario = scene();
    let stop = AtomicBool::new(false);
    for execution in [Execution::Pursuit, Execution::Rendezvous] {
        let opts = options(&scenario, execution);
        let rows = compare_values(&scenario, &CpuBackend, &opts, &stop, &|| {}).expect("compare");
        // The same plan, judged world by world here.
        let steps = world_steps(&scenario, &opts.run);
        let planning = world_trajectories(&scenario, opts.seed, steps);
        let truths: Vec<_> = (0..opts.samples)
            .map(|i| sample_world_after(&scenario, opts.world, &planning, opts.seed, i, steps))
            .collect();
        let out = t0_outcome(
            &scenario,
            &CpuBackend,
            Method::Ntp,
            &opts,
            &planning,
            &[],
            &stop,
            &|| {},
        )
        .expect("t0 plan");
        let judged: Vec<Option<f64>> = truths
            .iter()
            .map(|truth| judge_t0_plan(&scenario, &out.problem, &out.search.best, truth, execution))
            .collect();
        let reported: Vec<Option<f64>> = rows[0].values.iter().map(|(_, v)| *v).collect();
        assert_eq!(reported, judged, "{execution:?}");
        assert!(
            judged.iter().all(Option::is_some),
            "every world finished: {judged:?}"
        );
        // Under rendezvous Eval's robots fly blind to the forecast's meeting point while the
        // world's pursue what they see: the judge is not Eval.
        if execution == Execution::Rendezvous {
            let eval = out.search.eta as f64;
            assert!(
                judged.iter().any(|v| (v.unwrap() - eval).abs() > 1e-3),
                "the world agrees with Eval's η {eval} in every world: {judged:?}"
            );
        }
    }
}
