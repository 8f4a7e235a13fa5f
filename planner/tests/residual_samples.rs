//! Residual sampling (`Sampling::Residual`): Eval's sampled worlds are the predictor's own
//! errors on calibration trajectories, kept inside the conformal region.
//!
//! On a generated scene at t = 0, constant velocity has a one-point history and predicts
//! "stays here", so each residual sample of a moving target must be the target's position
//! now plus the displacement of one D_cal trajectory: a real motion of the target, drawn
//! from the data the radii were calibrated on. Disc sampling and planners without regions
//! draw no residuals; the draws follow the seed.

use gpu_rollouts::{CpuBackend, NO_RESIDUAL};
use planner::batch::PlanningProblem;
use planner::online::{OnlinePlanner, RunOptions, Sampling, SimWorld};
use planner::predict::dataset::DEFAULT_DATA_SEED;
use planner::predict::residuals::RESIDUAL_PATHS;
use planner::predict::{ConstantVelocity, DataSet, Split};
use planner::scene::{GeneratorParams, Scenario, generate};

fn scene() -> Scenario {
    generate(&GeneratorParams {
        seed: 1003,
        ..GeneratorParams::default()
    })
    .expect("generates")
    .scenario
}

fn problem(scenario: &Scenario, sampling: Sampling, regions: bool, seed: u64) -> PlanningProblem {
    let mut opts = RunOptions::for_scenario(scenario);
    opts.sampling = sampling;
    opts.use_regions = regions;
    opts.calibration_size = 200;
    opts.mcts.seed = seed;
    let mut world = SimWorld::new(scenario, 1, scenario.horizon_steps() + 1, Vec::new());
    let mut planner = OnlinePlanner::with_predictor(
        scenario,
        &CpuBackend,
        Box::new(ConstantVelocity::default()),
        opts,
    )
    .expect("planner");
    planner
        .initial_problem(&mut world)
        .expect("problem at t = 0")
}

#[test]
fn residual_samples_are_calibration_motions_inside_the_region() {
    let scenario = scene();
    let pp = problem(&scenario, Sampling::Residual, true, 5);
    let p = &pp.problem;
    p.validate().expect("valid");
    let targets = p.targets.len();
    let mut checked = 0;
    for (m, target) in scenario.targets.iter().enumerate() {
        let picks: Vec<u32> = (0..p.samples as usize)
            .map(|s| p.sample_residuals[s * targets + m])
            .collect();
        if !target.moves_by_model() {
            assert!(picks.iter().all(|&r| r == NO_RESIDUAL), "{}", target.name);
            continue;
        }
        let cal = DataSet::generate(
            &scenario,
            m,
            Split::Calibration,
            RESIDUAL_PATHS,
            DEFAULT_DATA_SEED,
        );
        let track = &p.targets[m];
        for (s, &pick) in picks.iter().enumerate() {
            assert_ne!(pick, NO_RESIDUAL, "{} sample {s}", target.name);
            assert_eq!(p.sample_offsets[s * targets + m], [0.0, 0.0]);
            let sample = p.sample(s, m);
            let at = |h: usize| gpu_rollouts::sim::target_at(p, m, h, sample);
            // Now: the observed position; then the forecast (here: that position) plus the
            // error of one calibration trajectory, which is its displacement.
            assert_eq!(at(0), track.path[0]);
            let matches = cal.trajectories.iter().any(|y| {
                (1..p.steps()).all(|h| {
                    let d = y[h.min(y.len() - 1)] - y[0];
                    let q = at(h);
                    let want = [track.path[h][0] + d.x as f32, track.path[h][1] + d.y as f32];
                    (q[0] - want[0]).abs() < 1e-2 && (q[1] - want[1]).abs() < 1e-2
                })
            });
            assert!(
                matches,
                "{} sample {s} is no calibration motion",
                target.name
            );
            let residual = sample.residual.expect("a residual path");
            for (h, r) in residual.iter().enumerate().skip(1) {
                assert!(
                    (r[0] * r[0] + r[1] * r[1]).sqrt() <= track.radius[h] * (1.0 + 1e-5) + 1e-3,
                    "{} sample {s} leaves the region at step {h}",
                    target.name
                );
                let (a, b) = (at(h - 1), at(h));
                let speed = gpu_rollouts::obstacle_map::distance(a, b) / p.dt;
                assert!(
                    speed <= track.max_speed * (1.0 + 1e-6),
                    "speed bound at step {h}"
                );
            }
            checked += 1;
        }
    }
    assert!(checked >= p.samples as usize, "a moving target was sampled");
    // Samples differ from one another: the draws are not one path repeated.
    let distinct: std::collections::BTreeSet<u32> = p.sample_residuals.iter().copied().collect();
    assert!(
        distinct.len() > p.samples as usize / 4,
        "{} distinct paths",
        distinct.len()
    );
}

#[test]
fn residual_draws_follow_the_seed_and_disc_or_no_regions_draw_none() {
    let scenario = scene();
    let a = problem(&scenario, Sampling::Residual, true, 5).problem;
    let b = problem(&scenario, Sampling::Residual, true, 5).problem;
    assert_eq!(a.sample_residuals, b.sample_residuals);
    assert_eq!(a.residual_paths, b.residual_paths);
    let c = problem(&scenario, Sampling::Residual, true, 6).problem;
    assert_ne!(
        a.sample_residuals, c.sample_residuals,
        "another seed, other draws"
    );
    for (sampling, regions) in [(Sampling::Disc, true), (Sampling::Residual, false)] {
        let p = problem(&scenario, sampling, regions, 5).problem;
        assert!(
            p.residual_paths.is_empty() && p.sample_residuals.is_empty(),
            "{sampling:?} {regions}"
        );
        if regions {
            // Disc samples keep their offsets in the unit disc.
            assert!(p.sample_offsets.iter().any(|o| o[0] != 0.0));
        }
    }
}
