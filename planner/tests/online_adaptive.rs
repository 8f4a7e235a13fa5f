//! Adaptive conformal regions inside the online loop: in a world whose targets move faster
//! than the model the predictor was calibrated on, fixed regions realise a joint coverage
//! below 1 − δ, while ACI (`RunOptions::adaptive`) lowers each missing target's working level
//! δ_t, widens its regions, and realises a higher coverage; the mission still completes.

use gpu_rollouts::CpuBackend;
use planner::online::{OnlinePlanner, RunOptions, RunReport, SimWorld};
use planner::predict::ConstantVelocity;
use planner::scene::Scenario;

const SHIFT: f64 = 1.8;
const MAX_TIME: f64 = 400.0;

fn run(s: &Scenario, seed: u64, adaptive: Option<f64>, speed: f64) -> RunReport {
    let mut opts = RunOptions::for_scenario(s);
    opts.mcts.max_iterations = Some(30);
    opts.mcts.budget = std::time::Duration::from_secs(60);
    opts.mcts.seed = seed;
    opts.calibration_size = 300;
    opts.max_time = MAX_TIME;
    opts.adaptive = adaptive;
    let backend = CpuBackend;
    let mut planner =
        OnlinePlanner::with_predictor(s, &backend, Box::new(ConstantVelocity::default()), opts)
            .expect("planner");
    let steps = (MAX_TIME / s.params.dt) as usize + s.horizon_steps() + 2;
    let mut world = SimWorld::with_speed_factor(s, seed, steps, Vec::new(), speed);
    planner.run(&mut world, &mut |_| {}).expect("run")
}

/// Mean joint coverage over the targets of several runs.
fn pooled(reports: &[RunReport]) -> f64 {
    let all: Vec<f64> = reports
        .iter()
        .flat_map(|r| r.joint_coverage.iter().map(|c| c.1))
        .collect();
    assert!(!all.is_empty(), "no predictions were checked");
    all.iter().sum::<f64>() / all.len() as f64
}

#[test]
fn aci_recovers_joint_coverage_when_targets_speed_up() {
    let s = Scenario::load("scene-2").expect("scene");
    let delta = s.params.delta;
    let seeds = [11, 12];
    let fixed: Vec<RunReport> = seeds.iter().map(|&k| run(&s, k, None, SHIFT)).collect();
    let adaptive: Vec<RunReport> = seeds
        .iter()
        .map(|&k| run(&s, k, Some(0.1), SHIFT))
        .collect();
    let (cf, ca) = (pooled(&fixed), pooled(&adaptive));
    eprintln!(
        "scene-2, targets ×{SHIFT}: joint coverage fixed {cf:.3}, adaptive {ca:.3} (1 − δ = {:.2})",
        1.0 - delta
    );
    assert!(
        cf < 1.0 - delta - 0.05,
        "the shift must break fixed regions: {cf:.3}"
    );
    assert!(ca > cf + 0.05, "adaptive {ca:.3} vs fixed {cf:.3}");
    for r in &adaptive {
        assert!(
            r.trace_accepted,
            "the mission completes with adaptive regions"
        );
        assert!(!r.adaptive_delta.is_empty());
        // A target that missed at all has had its level lowered below δ at some point; at the
        // end, the most-missed target's level sits below δ.
        let lowest = r
            .adaptive_delta
            .iter()
            .map(|d| d.1)
            .fold(f64::INFINITY, f64::min);
        assert!(lowest < delta, "{:?}", r.adaptive_delta);
    }
    assert!(fixed.iter().all(|r| r.adaptive_delta.is_empty()));
}
