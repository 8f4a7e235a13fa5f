//! Distribution shift: on targets 10 % faster than in training, fixed conformal regions fall
//! short of 1 − δ while adaptive conformal inference brings the realised coverage back.
//!
//! Bound tested: ACI guarantees, whatever the data, |realised miss rate − δ| ≤
//! (max(δ, 1 − δ) + γ)/(γ T) over T checks; with δ = 0.15, γ = 0.05 and T = 600 that is 0.03,
//! so adaptive coverage must be ≥ 1 − δ − 0.03. Fixed regions must miss by more than 0.05.

use planner::predict::eval::{shift_experiment, shift_times};
use planner::predict::shipped::shipped_predictor;
use planner::predict::{ConstantVelocity, Layout, Predictor, RegionRule, RnnKind};
use planner::scene::Scenario;

#[test]
fn adaptive_regions_recover_coverage_under_faster_targets() {
    let s = Scenario::load("scene-2").expect("scene");
    let lstm = shipped_predictor(&s, RnnKind::Lstm)
        .expect("shipped")
        .expect("fits");
    let times = shift_times(&Layout::for_scenario(&s));
    let (delta, gamma, count) = (0.15, 0.05, 600);
    let cv = ConstantVelocity::default();
    let cases: [(&dyn Predictor, RegionRule); 2] = [
        (&lstm, RegionRule::Normalized),
        (&cv, RegionRule::UnionBound),
    ];
    for (p, rule) in cases {
        for m in [0usize, 3] {
            let r = shift_experiment(&s, p, m, rule, delta, gamma, 1.1, count, 5, &times)
                .expect("runs");
            let name = &s.targets[m].name;
            assert!(
                r.fixed < 1.0 - delta - 0.05,
                "{name} {} {rule:?}: fixed coverage {:.3} should fall short under the shift",
                p.name(),
                r.fixed
            );
            assert!(
                r.adaptive >= 1.0 - delta - 0.03,
                "{name} {} {rule:?}: adaptive coverage {:.3}",
                p.name(),
                r.adaptive
            );
            assert!(r.adaptive > r.fixed);
        }
    }
}
