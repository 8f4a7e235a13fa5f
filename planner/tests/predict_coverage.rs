//! Conformal regions around the constant-velocity predictor cover fresh trajectories.
//!
//! Bound tested: with n = 300 fresh test trajectories per target (seeds never used for
//! calibration), the empirical joint coverage must be at least 1 − δ − 0.08. The conformal
//! guarantee is ≥ 1 − δ in expectation; 0.08 covers the 0.03 slack of the issue plus about
//! 2.4 standard deviations of a binomial proportion at n = 300 (σ ≈ 0.021 at p = 0.85).

use planner::predict::{Calibration, ConstantVelocity, Predictor, RegionRule, TrajectoryModel};
use planner::scene::Scenario;

fn joint_coverage(scene: &str, rule: RegionRule, delta: f64) -> Vec<(String, f64, f64)> {
    let s = Scenario::load(scene).expect("embedded scene");
    let (t, horizon) = (20usize, 20usize);
    let cv = ConstantVelocity::default();
    let mut out = Vec::new();
    for (m, target) in s.targets.iter().enumerate().filter(|(_, t)| !t.is_static()) {
        let model = TrajectoryModel::new(&s, m, s.params.dt, 200);
        let cal = model.sample_many(1_000 + m as u64, 500);
        let sigma = model.sample_many(2_000 + m as u64, 200);
        let c =
            Calibration::fit(&cv, m, &cal, &sigma, rule, delta, &[t], horizon).expect("calibrates");
        let radii = c.radii_at(t);
        assert!(
            radii.iter().all(|r| r.is_finite()),
            "{scene}/{}: finite radii",
            target.name
        );
        let test = model.sample_many(9_000_000 + m as u64, 300);
        let inside = test
            .iter()
            .filter(|y| {
                let pred = cv.predict(m, &y[..=t], horizon).expect("prediction");
                pred.iter()
                    .enumerate()
                    .all(|(h, p)| (y[t + 1 + h] - p).norm() <= radii[h])
            })
            .count();
        let mean_radius = radii.iter().sum::<f64>() / radii.len() as f64;
        out.push((
            target.name.clone(),
            inside as f64 / test.len() as f64,
            mean_radius,
        ));
    }
    out
}

#[test]
fn joint_coverage_holds_for_both_rules_in_both_scenes() {
    for scene in ["scene-1", "scene-2"] {
        for delta in [0.15, 0.05] {
            for rule in [RegionRule::UnionBound, RegionRule::Normalized] {
                for (name, coverage, _) in joint_coverage(scene, rule, delta) {
                    assert!(
                        coverage >= 1.0 - delta - 0.08,
                        "{scene}/{name} {rule:?} δ = {delta}: coverage {coverage:.3}"
                    );
                }
            }
        }
    }
}

#[test]
fn normalized_regions_are_tighter_than_union_bound_ones() {
    let union = joint_coverage("scene-1", RegionRule::UnionBound, 0.15);
    let normalized = joint_coverage("scene-1", RegionRule::Normalized, 0.15);
    let total = |v: &[(String, f64, f64)]| v.iter().map(|x| x.2).sum::<f64>();
    assert!(
        total(&normalized) < total(&union),
        "normalized {normalized:?} vs union {union:?}"
    );
}
