//! Conformal regions around the shipped LSTM and GRU predictors (and constant velocity) cover
//! fresh trajectories jointly over the horizon, in both scenes, under both rules, for δ = 0.15
//! and δ = 0.05; normalised regions are tighter than union-bound ones.
//!
//! Bound tested: n = 300 fresh test trajectories per target (a test seed never used for
//! D_tra/D_cal), each predicted at the 30 prediction times of the first horizon (every 10 s);
//! the joint coverage pooled over the 9000 (trajectory, time) pairs must be at least
//! 1 − δ − 0.05. The conformal guarantee is ≥ 1 − δ in expectation; given D_cal (K = 1000) the
//! coverage at one time has a standard deviation of about √(δ(1−δ)/K) ≈ 0.011, and the test
//! sample adds at most √(0.1275/300) ≈ 0.021 (less when pooled over times), so 0.05 is more than
//! two standard deviations of the worst case. `umbrella predict eval` checks the bound
//! (1 − δ − 0.03 with 500 trajectories) on the full figures.

use planner::predict::eval::{EvalOptions, evaluate_target, evaluate_target_deltas};
use planner::predict::shipped::shipped_predictor;
use planner::predict::{ConstantVelocity, Predictor, RnnKind};
use planner::scene::Scenario;

fn predictors(s: &Scenario) -> Vec<Box<dyn Predictor>> {
    let mut out: Vec<Box<dyn Predictor>> = vec![Box::new(ConstantVelocity::default())];
    for kind in [RnnKind::Lstm, RnnKind::Gru] {
        let p = shipped_predictor(s, kind)
            .unwrap_or_else(|| panic!("{}: no shipped {} weights", s.name, kind.name()))
            .expect("shipped weights fit their scene");
        out.push(Box::new(p));
    }
    out
}

#[test]
fn joint_coverage_holds_for_every_predictor_rule_and_delta_in_both_scenes() {
    for scene in ["scene-1", "scene-2"] {
        let s = Scenario::load(scene).expect("embedded scene");
        for p in predictors(&s) {
            let opts = EvalOptions {
                test_seed: 424_242,
                test_count: 300,
                ..EvalOptions::default()
            };
            for m in (0..s.targets.len()).filter(|&m| !s.targets[m].is_static()) {
                let deltas = [0.15, 0.05];
                let evals =
                    evaluate_target_deltas(&s, p.as_ref(), m, &opts, &deltas).expect("evaluates");
                for (e, delta) in evals.iter().zip(deltas) {
                    let bound = 1.0 - delta - 0.05;
                    assert!(
                        e.coverage >= bound && e.coverage_normalized >= bound,
                        "{scene}/{} {} δ = {delta}: coverage union {:.3}, normalized {:.3} < {bound}",
                        e.name,
                        p.name(),
                        e.coverage,
                        e.coverage_normalized
                    );
                    assert!(
                        e.mean_radius.is_finite() && e.mean_radius_normalized.is_finite(),
                        "{scene}/{} {}: finite radii with K = 1000",
                        e.name,
                        p.name()
                    );
                }
            }
        }
    }
}

#[test]
fn normalized_regions_are_tighter_than_union_bound_ones_for_the_networks() {
    for scene in ["scene-1", "scene-2"] {
        let s = Scenario::load(scene).expect("embedded scene");
        for p in predictors(&s).iter().skip(1) {
            let opts = EvalOptions {
                test_count: 100,
                ..EvalOptions::default()
            };
            for m in (0..s.targets.len()).filter(|&m| !s.targets[m].is_static()) {
                let e = evaluate_target(&s, p.as_ref(), m, &opts).expect("evaluates");
                assert!(
                    e.mean_radius_normalized < e.mean_radius,
                    "{scene}/{} {}: normalized {:.2} vs union {:.2}",
                    e.name,
                    p.name(),
                    e.mean_radius_normalized,
                    e.mean_radius
                );
            }
        }
    }
}

#[test]
fn networks_beat_constant_velocity_on_ade_in_scene_2() {
    let s = Scenario::load("scene-2").expect("embedded scene");
    let ps = predictors(&s);
    let opts = EvalOptions {
        test_count: 100,
        cal_size: 100,
        ..EvalOptions::default()
    };
    for m in (0..s.targets.len()).filter(|&m| !s.targets[m].is_static()) {
        let cv = evaluate_target(&s, ps[0].as_ref(), m, &opts).expect("cv");
        for p in &ps[1..] {
            let e = evaluate_target(&s, p.as_ref(), m, &opts).expect("rnn");
            assert!(
                e.ade < cv.ade,
                "scene-2/{} {}: ADE {:.2} vs cv {:.2}",
                e.name,
                p.name(),
                e.ade,
                cv.ade
            );
        }
    }
}
