//! Sampled worlds that err the way the predictor errs: the errors `Y − Ŷ` of calibration
//! trajectories, kept as whole paths over the horizon.
//!
//! Disc samples shift the whole forecast by one offset in the region, scaled by `G_h` at every
//! step. A predictor's real errors look different: they are mostly along the track (a speed
//! error), they grow unevenly, and they turn where the target turns. A [`ResidualBank`] keeps
//! the first [`RESIDUAL_PATHS`] trajectories of D_cal of one target (the trajectories its
//! radii were calibrated on; D_cal is i.i.d., so they are a random subset) and, for each grid
//! prediction time, the predictor's error path on each of them. The planner keeps the paths
//! that stay inside the conformal region at every step ([`inside`]; the `1 − δ` share the
//! guarantee covers) and draws the deviation of each sampled world from those.

use std::sync::{Arc, OnceLock};

use nalgebra::Vector2;

use super::conformal::error_rows;
use super::dataset::{DataSet, Layout, Split};
use super::{PredictError, Predictor, Trajectory};
use crate::scene::Scenario;

/// Calibration trajectories per target whose error paths the samples are drawn from.
pub const RESIDUAL_PATHS: usize = 128;

/// One error path: `Y − Ŷ` at the horizon steps `t+1..t+H`.
pub type ErrorPath = Arc<[Vector2<f64>]>;

/// The predictor's error paths on the calibration trajectories of one target, per grid
/// prediction time, computed the first time a time is asked for.
#[derive(Debug)]
pub struct ResidualBank {
    target: usize,
    trajectories: Vec<Trajectory>,
    times: Vec<usize>,
    horizon: usize,
    by_time: Vec<OnceLock<Result<Vec<ErrorPath>, PredictError>>>,
}

impl ResidualBank {
    /// The bank of target `m` of `scenario`: the first `count` trajectories of its D_cal (base
    /// seed `data_seed`), on the scene's grid of prediction times.
    pub fn new(scenario: &Scenario, m: usize, count: usize, data_seed: u64) -> ResidualBank {
        let layout = Layout::for_scenario(scenario);
        let cal = DataSet::generate(scenario, m, Split::Calibration, count, data_seed);
        ResidualBank {
            target: m,
            trajectories: cal.trajectories,
            by_time: layout.times.iter().map(|_| OnceLock::new()).collect(),
            times: layout.times,
            horizon: layout.horizon,
        }
    }

    /// The error paths of `predictor` for a prediction at step `t` (the latest grid time not
    /// after `t`, as the radii use).
    pub fn at(&self, predictor: &dyn Predictor, t: usize) -> Result<&[ErrorPath], PredictError> {
        let k = self.times.iter().rposition(|&g| g <= t).unwrap_or(0);
        let Some(cell) = self.by_time.get(k) else {
            return Ok(&[]);
        };
        cell.get_or_init(|| {
            let rows = error_rows(
                predictor,
                self.target,
                &self.trajectories,
                self.times[k],
                self.horizon,
            )?;
            Ok(rows.into_iter().map(ErrorPath::from).collect())
        })
        .as_deref()
        .map_err(Clone::clone)
    }
}

/// Whether an error path stays within the radii at every step (a path longer than the radii
/// is checked on their steps).
pub fn inside(path: &[Vector2<f64>], radius: &[f64]) -> bool {
    path.len() <= radius.len() && path.iter().zip(radius).all(|(e, g)| e.norm() <= *g)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::predict::ConstantVelocity;

    #[test]
    fn error_paths_are_the_truth_minus_the_forecast_and_are_kept_per_time() {
        let scenario = crate::scene::Scenario::load("scene-1").expect("scene-1");
        let m = (0..scenario.targets.len())
            .find(|&m| scenario.targets[m].moves_by_model())
            .expect("a moving target");
        let bank = ResidualBank::new(&scenario, m, 8, 7);
        let cv = ConstantVelocity::default();
        let paths = bank.at(&cv, 0).expect("cv predicts");
        assert_eq!(paths.len(), 8);
        let layout = Layout::for_scenario(&scenario);
        assert!(paths.iter().all(|p| p.len() == layout.horizon));
        // At t = 0 constant velocity predicts "stays at the first point": the error is the
        // trajectory's displacement.
        let y = &bank.trajectories[3];
        for h in [1usize, 10, layout.horizon] {
            let want = y[h] - y[0];
            assert!((paths[3][h - 1] - want).norm() < 1e-9, "step {h}");
        }
        // The same grid time gives the same (cached) paths; a later one other paths.
        let again = bank.at(&cv, layout.times[1] - 1).expect("cv");
        assert!(std::ptr::eq(paths, again));
        let later = bank.at(&cv, layout.times[1]).expect("cv");
        assert_ne!(later[3][0], paths[3][0]);
    }

    #[test]
    fn inside_checks_every_step() {
        let path = [Vector2::new(1.0, 0.0), Vector2::new(0.0, 2.0)];
        assert!(inside(&path, &[1.0, 2.0]));
        assert!(!inside(&path, &[1.0, 1.9]));
        assert!(!inside(&path, &[1.0]));
    }
}
