//! The online loop's predictor: the shipped LSTM with its stored radii by default, stored
//! radii equal to what calibration computes now, and clear errors for misfits.

use gpu_rollouts::CpuBackend;
use planner::online::{OnlinePlanner, RunOptions};
use planner::predict::calibrate_scene;
use planner::predict::shipped::{PredictorChoice, select};
use planner::predict::{ConstantVelocity, RegionRule, RnnKind};
use planner::scene::Scenario;

#[test]
fn shipped_radii_are_what_calibration_computes() {
    let s = Scenario::load("lab").expect("scene");
    let sel = select(&s, None, None).expect("selects");
    assert!(
        sel.description.starts_with("predictor: lstm"),
        "{}",
        sel.description
    );
    let stored = sel
        .calibration_for(RegionRule::Normalized, s.params.delta, 1000)
        .expect("stored calibration for the scene's δ");
    assert!(
        sel.calibration_for(RegionRule::UnionBound, s.params.delta, 1000)
            .is_none()
    );
    assert!(
        sel.calibration_for(RegionRule::Normalized, 0.1, 1000)
            .is_none()
    );
    let fresh = calibrate_scene(
        &s,
        sel.predictor.as_ref(),
        RegionRule::Normalized,
        1000,
        s.horizon_steps(),
    )
    .expect("calibrates");
    // The shipped radii were calibrated on the grid of their time (every 10 s from step 0);
    // today's grid adds the steps of the first 10 s, so they are compared on the shipped times.
    assert_eq!(stored.len(), fresh.len());
    for (a, b) in stored.iter().zip(&fresh) {
        assert_eq!(a.radii.len(), a.times.len());
        for (t, ra) in a.times.iter().zip(&a.radii) {
            let j = b.times.iter().position(|u| u == t);
            let j = j.unwrap_or_else(|| panic!("shipped time {t} is not on today's grid"));
            assert_eq!(ra.len(), b.radii[j].len());
            for (x, y) in ra.iter().zip(&b.radii[j]) {
                assert!(
                    (x - y).abs() <= 1e-4 * y.abs().max(1.0),
                    "t {t}: {x} vs {y}"
                );
            }
        }
    }
}

#[test]
fn misfits_are_clear_errors_or_fall_back_to_cv() {
    let mut s = Scenario::load("scene-1").expect("scene");
    if let planner::scene::Motion::Piecewise(r) = &mut s.targets[0].motion {
        r.speed *= 2.0;
    }
    let sel = select(&s, None, None).expect("falls back");
    assert!(
        sel.description.contains("do not fit"),
        "{}",
        sel.description
    );
    let err = select(&s, Some(PredictorChoice::Rnn(RnnKind::Gru)), None)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("trained for scene `scene-1` with other targets"),
        "{err}"
    );

    let s = Scenario::load("scene-1").expect("scene");
    let opts = RunOptions::for_scenario(&s);
    let err = OnlinePlanner::with_calibration(
        &s,
        &CpuBackend,
        Box::new(ConstantVelocity::default()),
        Vec::new(),
        opts.clone(),
    )
    .err()
    .expect("rejects")
    .to_string();
    assert!(err.contains("expected 7 targets"), "{err}");
    assert!(OnlinePlanner::new(&s, &CpuBackend, opts).is_ok());
}
