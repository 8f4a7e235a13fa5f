//! The wgpu backend against the CPU backend on the real problems of every embedded scene.
//!
//! Each scene's problem at t = 0 (built by the online planner from a simulated world) is run
//! with randomized partial plans and seeds, and with ε and α varied; completed assignments must
//! be identical and CVaR / mean / nominal makespans within 1e-4 relative (bit-identical on
//! lavapipe, which the test reports). A whole CP-MCTS search (leaf-batched) must also give the
//! same plan on both backends.
//!
//! Needs a GPU adapter (Mesa lavapipe is enough): fails under CI, else prints "skipped: …"
//! (`test_support::require_peer`).

use std::time::Duration;

use gpu_rollouts::testgen::random_plans;
use gpu_rollouts::{
    Arithmetic, Backend, CpuBackend, Execution, RolloutOrder, WgpuBackend, WgpuOptions,
};
use planner::batch::PlanningProblem;
use planner::mcts::{MctsParams, SearchResult, search_with_leaf_batch};
use planner::online::{OnlinePlanner, RunOptions, SimWorld};
use planner::scene::{Scenario, builtin_names};

const TOLERANCE: f32 = gpu_rollouts::sim::ETA_TOLERANCE;

fn gpu() -> Option<WgpuBackend> {
    gpu_with(WgpuOptions::default())
}

fn gpu_with(options: WgpuOptions) -> Option<WgpuBackend> {
    match WgpuBackend::with_options(options) {
        Ok(g) => Some(g),
        Err(e) => test_support::require_peer(
            None,
            &format!("a GPU adapter for wgpu ({e})"),
            test_support::install::GPU,
        ),
    }
}

fn initial_problem(name: &str, seed: u64) -> PlanningProblem {
    problem_of(&Scenario::load(name).expect("embedded scene"), seed)
}

/// Scene-1 with 84 more robots (32 of each type, 96 in all) along the park's edges.
fn wide_scene_1() -> Scenario {
    wide_scene_n(28)
}

fn wide_scene_n(per_type: usize) -> Scenario {
    let mut text = planner::scene::builtin_source("scene-1")
        .unwrap()
        .to_string();
    for (k, ty) in ["Gf", "Gs", "U"]
        .iter()
        .flat_map(|t| std::iter::repeat_n(t, per_type))
        .enumerate()
    {
        let (x, y) = (40.0 + 20.0 * (k % 36) as f64, [20.0, 40.0, 760.0][k / 36]);
        text.push_str(&format!(
            "\n[[robots]]\nname = \"{ty}x{k}\"\ntype = \"{ty}\"\nposition = [{x:.1}, {y:.1}]\n"
        ));
    }
    Scenario::from_toml_str(&text, "wide-scene-1.toml").expect("96 robots load")
}

/// The scene's problem at t = 0, with earliest-start rollouts (the default).
fn problem_of(scenario: &Scenario, seed: u64) -> PlanningProblem {
    problem_with(scenario, seed, RolloutOrder::Earliest)
}

/// The scene's problem at t = 0 with `rollout` and rendezvous execution: its legs end at
/// continuous times (pursuit, the default, is tested on its own:
/// [`pursuit_on_the_embedded_scenes_answers_as_the_cpu`]).
fn problem_with(scenario: &Scenario, seed: u64, rollout: RolloutOrder) -> PlanningProblem {
    problem_under(scenario, seed, rollout, Execution::Rendezvous)
}

fn problem_under(
    scenario: &Scenario,
    seed: u64,
    rollout: RolloutOrder,
    execution: Execution,
) -> PlanningProblem {
    let mut world = SimWorld::new(scenario, seed, scenario.horizon_steps() + 1, Vec::new());
    let mut opts = RunOptions::for_scenario(scenario);
    opts.calibration_size = 200;
    opts.rollout = rollout;
    opts.execution = execution;
    let mut planner = OnlinePlanner::new(scenario, &CpuBackend, opts).expect("planner");
    planner
        .initial_problem(&mut world)
        .expect("problem at t = 0")
}

/// Asserts that every batch of `gpu` since its last `take_stats` ran on the device: none on
/// the CPU except, on a software adapter, batches past its loop limit (counted as cut short)
/// where `cut_short_allowed`; no spot-check dispute; the device kept.
fn assert_on_device(gpu: &WgpuBackend, cut_short_allowed: bool) {
    let stats = gpu.take_stats();
    assert_eq!(gpu.failure(), None, "the device was given up: {stats:?}");
    assert_eq!(stats.disputed_plans, 0, "{stats:?}");
    if cut_short_allowed && gpu.is_software() {
        assert_eq!(
            stats.cpu_plans > 0,
            stats.cut_short_batches > 0,
            "{stats:?}"
        );
    } else {
        assert_eq!(
            stats.cpu_plans, 0,
            "a batch fell back to the CPU: {stats:?}"
        );
    }
}

/// A 16-leaf batched search on scene-1 (seed 3, capped at `iterations`), on the CPU and on
/// `gpu`: (CPU result, GPU result).
fn searches_on_both(gpu: &WgpuBackend, iterations: usize) -> (SearchResult, SearchResult) {
    let pp = initial_problem("scene-1", 1);
    let params = MctsParams {
        budget: Duration::from_secs(600),
        max_iterations: Some(iterations),
        seed: 3,
        ..MctsParams::default()
    };
    let on_cpu = search_with_leaf_batch(&pp.problem, &pp.vstar, &CpuBackend, &params, 16)
        .expect("cpu search");
    let on_gpu =
        search_with_leaf_batch(&pp.problem, &pp.vstar, gpu, &params, 16).expect("gpu search");
    (on_cpu, on_gpu)
}

fn close(a: f32, b: f32) -> bool {
    (a - b).abs() <= TOLERANCE * a.abs().max(b.abs()).max(1.0)
}

#[test]
fn every_scene_gives_identical_assignments_on_gpu_and_cpu() {
    let Some(gpu) = gpu() else { return };
    let (mut total, mut exact) = (0usize, 0usize);
    for (k, name) in builtin_names().into_iter().enumerate() {
        let pp = initial_problem(name, 7 + k as u64);
        assert!(!pp.problem.subtasks.is_empty(), "{name}: nothing to plan");
        for (variant, (epsilon, alpha)) in
            [(None, None), (Some(0.0), Some(0.1)), (Some(1.0), Some(1.0))]
                .into_iter()
                .enumerate()
        {
            let mut problem = pp.problem.clone();
            if let Some(e) = epsilon {
                problem.epsilon = e;
            }
            if let Some(a) = alpha {
                problem.alpha = a;
            }
            let plans = random_plans(&problem, 1000 * k as u32 + variant as u32, 48);
            let cpu = CpuBackend.run(&problem, &plans).expect("cpu");
            let g = gpu.run(&problem, &plans).expect("gpu");
            for (i, (c, g)) in cpu.iter().zip(&g).enumerate() {
                let at = format!("{name} variant {variant} plan {i}");
                assert_eq!(c.assignment, g.assignment, "{at}: assignments differ");
                assert!(close(c.cvar, g.cvar), "{at}: cvar {} vs {}", c.cvar, g.cvar);
                assert!(close(c.mean, g.mean), "{at}: mean {} vs {}", c.mean, g.mean);
                assert!(
                    close(c.nominal, g.nominal),
                    "{at}: nominal {} vs {}",
                    c.nominal,
                    g.nominal
                );
                total += 1;
                exact += usize::from(c == g);
            }
        }
    }
    eprintln!(
        "{exact}/{total} outcomes bit-identical on {}",
        gpu.adapter_name()
    );
    if gpu.is_software() && gpu.arithmetic() == Arithmetic::Exact {
        assert_eq!(
            exact, total,
            "the exact build on a software adapter is bit-exact"
        );
    }
    assert_on_device(&gpu, false);
}

#[test]
fn a_leaf_batched_search_finds_the_same_plan_on_both_backends() {
    let Some(gpu) = gpu() else { return };
    let (on_cpu, on_gpu) = searches_on_both(&gpu, 48);
    assert_eq!(on_cpu.best, on_gpu.best);
    assert_eq!(on_cpu.nodes, on_gpu.nodes);
    assert_eq!(on_cpu.simulations, on_gpu.simulations);
    assert!(
        close(on_cpu.eta, on_gpu.eta),
        "{} vs {}",
        on_cpu.eta,
        on_gpu.eta
    );
    assert_on_device(&gpu, false);
}

#[test]
fn with_96_robots_the_gpu_backend_answers_as_the_cpu() {
    let Some(gpu) = gpu() else { return };
    let scenario = wide_scene_1();
    assert_eq!(scenario.robots.len(), 96);
    let pp = problem_of(&scenario, 5);
    // Some feasible groups hold robots past index 64, and some subtasks have thousands.
    assert!(pp.problem.groups.iter().flatten().any(|&n| n >= 64));
    assert!(pp.problem.subtasks.iter().any(|s| s.group_count > 4000));
    let plans = random_plans(&pp.problem, 96, 32);
    let cpu = CpuBackend.run(&pp.problem, &plans).expect("cpu");
    let g = gpu.run(&pp.problem, &plans).expect("gpu");
    assert_eq!(cpu, g, "the backend's answers equal the CPU's");
    // On lavapipe its rollouts pass llvmpipe's loop limit (counted, run on the CPU).
    assert_on_device(&gpu, true);
}

/// On lavapipe, scene-1 with 96 robots takes the rollout kernel past llvmpipe's limit of 65535
/// loop iterations per invocation (every loop then ends at once and the rollout stops picking).
/// The kernels see it (a probe loop at their end cannot finish) and the backend runs those
/// batches on the CPU, keeping the device for the rest.
#[test]
fn past_a_software_adapters_loop_limit_batches_run_on_the_cpu_with_the_same_results() {
    let Some(gpu) = gpu() else { return };
    let software = gpu.is_software();
    let pp = problem_of(&wide_scene_1(), 5);
    let plans = random_plans(&pp.problem, 96, 32);
    let cpu = CpuBackend.run(&pp.problem, &plans).expect("cpu");
    let _ = gpu.take_stats();
    let g = gpu.run(&pp.problem, &plans).expect("gpu");
    assert_eq!(cpu, g);
    assert_eq!(gpu.failure(), None, "the device is kept");
    let stats = gpu.take_stats();
    if software {
        assert!(stats.cut_short_batches > 0, "{stats:?}");
    }
    // A small problem after it runs on the device again.
    let small = initial_problem("scene-1", 1);
    let plans = random_plans(&small.problem, 7, 8);
    assert_eq!(
        CpuBackend.run(&small.problem, &plans).unwrap(),
        gpu.run(&small.problem, &plans).unwrap()
    );
    assert_eq!(
        gpu.take_stats().cpu_plans,
        0,
        "the small batch ran on the device"
    );
}

/// Both rollout orders on the embedded scenes run on the device (lavapipe included: with one
/// cached arrival per robot and target, an earliest-start rollout stays within llvmpipe's loop
/// limit) and answer as the CPU.
#[test]
fn both_rollout_orders_run_on_the_device_and_answer_as_the_cpu() {
    let Some(gpu) = gpu() else { return };
    let cases = ["scene-1", "scene-2"].into_iter().flat_map(|name| {
        [
            (name, RolloutOrder::Earliest),
            (name, RolloutOrder::Uniform),
        ]
    });
    for (k, (name, rollout)) in cases.enumerate() {
        let scenario = Scenario::load(name).expect("embedded scene");
        let pp = problem_with(&scenario, 3 + k as u64, rollout);
        let plans = random_plans(&pp.problem, 50 + k as u32, 16);
        let cpu = CpuBackend.run(&pp.problem, &plans).expect("cpu");
        let _ = gpu.take_stats();
        let g = gpu.run(&pp.problem, &plans).expect("gpu");
        let stats = gpu.take_stats();
        assert_eq!(cpu, g, "{name}, {rollout:?}");
        assert_eq!(
            stats.cpu_plans,
            0,
            "{name}, {rollout:?}: {} of {} plans ran on the CPU",
            stats.cpu_plans,
            plans.len()
        );
    }
    assert_eq!(gpu.failure(), None);
}

/// Under pursuit every robot steps through every step of its way (`sim::pursuit_step`), with
/// a visibility test per step on the ground: on the embedded scenes one sample takes more
/// than llvmpipe's loop limit, and on a software adapter the evaluation goes on from saved
/// states (see `shaders/README.md`). On every adapter every batch runs on the device and the
/// answers are the CPU's.
#[test]
fn pursuit_on_the_embedded_scenes_answers_as_the_cpu() {
    // Its own backend: the statistics are its batches' alone.
    let Some(gpu) = gpu_with(WgpuOptions::default()) else {
        return;
    };
    for name in ["scene-1", "scene-2", "lab"] {
        let scenario = Scenario::load(name).expect("embedded scene");
        let pp = problem_under(&scenario, 3, RolloutOrder::Earliest, Execution::Pursuit);
        assert_eq!(pp.problem.execution, Execution::Pursuit);
        let plans = random_plans(&pp.problem, 11, 12);
        let cpu = CpuBackend.run(&pp.problem, &plans).expect("cpu");
        let g = gpu.run(&pp.problem, &plans).expect("gpu");
        for (c, d) in cpu.iter().zip(&g) {
            assert_eq!(c.assignment, d.assignment, "{name}");
            assert!(close(c.cvar, d.cvar) && close(c.mean, d.mean), "{name}");
        }
    }
    assert_on_device(&gpu, false);
}

/// The lossy build (division and sqrt off by up to 2 ulp, a stand-in for hardware) on every
/// embedded scene's problem at t = 0, where hand-written coordinates give exact ties (scene-1:
/// Gs2 at (120, 60) to s2 at (120, 740) is 680 = 5·134 + 10, within proximity at exactly a
/// step): every batch stays on the device, every completed assignment is the CPU's and every
/// η within the tolerance; a leaf-batched search finds a plan whose η is within the tolerance
/// of the CPU's.
#[test]
fn the_lossy_build_decides_every_scene_as_the_cpu() {
    let Some(gpu) = gpu_with(WgpuOptions {
        arithmetic: Arithmetic::Lossy,
        ..WgpuOptions::default()
    }) else {
        return;
    };
    assert!(gpu.self_check().contains("passed"), "{}", gpu.self_check());
    let (mut total, mut exact, mut worst) = (0usize, 0usize, 0.0f32);
    for (k, name) in builtin_names().into_iter().enumerate() {
        let pp = initial_problem(name, 7 + k as u64);
        let plans = random_plans(&pp.problem, 1000 * k as u32, 24);
        let cpu = CpuBackend.run(&pp.problem, &plans).expect("cpu");
        let g = gpu.run(&pp.problem, &plans).expect("gpu");
        for (i, (c, d)) in cpu.iter().zip(&g).enumerate() {
            let at = format!("{name} plan {i}");
            assert_eq!(c.assignment, d.assignment, "{at}: assignments differ");
            for (what, x, y) in [
                ("cvar", c.cvar, d.cvar),
                ("mean", c.mean, d.mean),
                ("nominal", c.nominal, d.nominal),
            ] {
                assert!(close(x, y), "{at}: {what} cpu {x} vs gpu {y}");
                worst = worst.max((x - y).abs() / x.abs().max(y.abs()).max(1.0));
            }
            total += 1;
            exact += usize::from(c == d);
        }
    }
    eprintln!(
        "lossy build: {exact}/{total} outcomes bit-identical, largest relative difference \
         {worst:e} (tolerance {TOLERANCE:e})"
    );
    assert!(exact < total, "the lossy build changed no result");
    let (on_cpu, on_gpu) = searches_on_both(&gpu, 32);
    assert!(
        close(on_cpu.eta, on_gpu.eta),
        "η {} vs {}",
        on_cpu.eta,
        on_gpu.eta
    );
    eprintln!(
        "lossy search: the same plan: {}, η {} vs {}",
        on_cpu.best == on_gpu.best,
        on_cpu.eta,
        on_gpu.eta
    );
    assert_on_device(&gpu, false);
}
