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
//!
//! The paths are kept in the *track frame* of the forecast they were measured against
//! (component along the forecast's first move, component to its left; [`heading`]), and a
//! sampled world turns them into the frame of its own forecast ([`to_world`]). A target that
//! slowed down or turned back on a calibration trajectory then slows down or turns back in the
//! sample too, whatever its direction. Added in the world's frame, the same error path would
//! carry the difference of the two trajectories' velocities as a drift: on a target heading
//! north, the error of one that had been heading east, `Y − Ŷ`, adds a drift to the west and
//! the south, up to twice the target's speed, in a straight line. The norms do not change, so
//! the paths inside the conformal radii are the same in either frame.

use std::sync::{Arc, OnceLock};

use nalgebra::{Point2, Vector2};

use super::conformal::forecasts_and_errors;
use super::dataset::{DataSet, Layout, Split};
use super::{PredictError, Predictor, Trajectory};
use crate::scene::Scenario;

/// Calibration trajectories per target whose error paths the samples are drawn from.
pub const RESIDUAL_PATHS: usize = 128;

/// One error path: `Y − Ŷ` at the horizon steps `t+1..t+H`, in the track frame of its forecast
/// (see the module's documentation).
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
        let time = self.times[k];
        cell.get_or_init(|| {
            let rows = forecasts_and_errors(
                predictor,
                self.target,
                &self.trajectories,
                time,
                self.horizon,
            )?;
            Ok(rows
                .into_iter()
                .zip(&self.trajectories)
                .map(|((forecast, errors), y)| {
                    let u = heading(y[time.min(y.len() - 1)], &forecast);
                    errors.iter().map(|e| to_track(*e, u)).collect()
                })
                .collect())
        })
        .as_deref()
        .map_err(Clone::clone)
    }
}

/// A forecast moves less than this (m) over its whole horizon: it has no direction.
const STILL: f64 = 1e-6;

/// The unit direction of a forecast's first move away from `origin` (its first point that is
/// more than a micrometre away), or +x when it never moves: the along-track axis of the
/// frame its error paths are kept in.
pub fn heading(origin: Point2<f64>, forecast: &[Point2<f64>]) -> Vector2<f64> {
    forecast
        .iter()
        .map(|p| p - origin)
        .find(|d| d.norm() > STILL)
        .map_or(Vector2::x(), |d| d / d.norm())
}

/// An error `e` (world frame) in the track frame of heading `u`: (along, left).
pub fn to_track(e: Vector2<f64>, u: Vector2<f64>) -> Vector2<f64> {
    Vector2::new(e.dot(&u), u.x * e.y - u.y * e.x)
}

/// An error in the track frame of heading `u` back in the world frame ([`to_track`]'s inverse).
pub fn to_world(e: Vector2<f64>, u: Vector2<f64>) -> Vector2<f64> {
    Vector2::new(e.x * u.x - e.y * u.y, e.x * u.y + e.y * u.x)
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

    /// Scene-1, its first moving target and that target's bank of 8 error paths.
    fn scene_1_bank() -> (Scenario, usize, ResidualBank) {
        let scenario = Scenario::load("scene-1").expect("scene-1");
        let m = (0..scenario.targets.len())
            .find(|&m| scenario.targets[m].moves_by_model())
            .expect("a moving target");
        let bank = ResidualBank::new(&scenario, m, 8, 7);
        (scenario, m, bank)
    }

    #[test]
    fn error_paths_are_the_truth_minus_the_forecast_and_are_kept_per_time() {
        let (scenario, _, bank) = scene_1_bank();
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
    fn track_frame_paths_keep_the_errors_norms_and_turn_back_exactly() {
        let u = Vector2::new(0.6, 0.8);
        let e = Vector2::new(3.0, -1.0);
        let t = to_track(e, u);
        assert!((t.norm() - e.norm()).abs() < 1e-12);
        assert!((to_world(t, u) - e).norm() < 1e-12);
        // Along the heading is +x of the frame, its left +y.
        assert!((to_track(u, u) - Vector2::x()).norm() < 1e-12);
        assert!((to_track(Vector2::new(-0.8, 0.6), u) - Vector2::y()).norm() < 1e-12);
        let o = Point2::new(1.0, 1.0);
        assert_eq!(
            heading(o, &[o, o]),
            Vector2::x(),
            "a still forecast has no direction"
        );
        let h = heading(o, &[o, Point2::new(1.0, 3.0)]);
        assert!((h - Vector2::y()).norm() < 1e-12);

        // The bank's paths have the norms of the errors, so the radii keep the same paths.
        let (scenario, m, bank) = scene_1_bank();
        let cv = ConstantVelocity::default();
        let t = Layout::for_scenario(&scenario).times[12];
        let paths = bank.at(&cv, t).expect("cv predicts");
        let rows = super::super::conformal::error_rows(&cv, m, &bank.trajectories, t, 20)
            .expect("cv predicts");
        for (p, row) in paths.iter().zip(&rows) {
            for (a, b) in p.iter().zip(row) {
                assert!((a.norm() - b.norm()).abs() < 1e-9);
            }
        }
        assert!(
            paths
                .iter()
                .zip(&rows)
                .any(|(p, row)| (p[5] - row[5]).norm() > 1e-6),
            "a moving forecast's paths are turned"
        );
    }

    #[test]
    fn inside_checks_every_step() {
        let path = [Vector2::new(1.0, 0.0), Vector2::new(0.0, 2.0)];
        assert!(inside(&path, &[1.0, 2.0]));
        assert!(!inside(&path, &[1.0, 1.9]));
        assert!(!inside(&path, &[1.0]));
    }
}
