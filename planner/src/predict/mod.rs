//! Target prediction (paper section III-A): trajectory generators, predictors behind one
//! [`Predictor`] trait, and conformal prediction regions that turn a point forecast into a
//! [`Forecast`] `{Ŷ, G, v*}` with a joint coverage guarantee over the horizon.

pub mod adaptive;
#[cfg(feature = "rnn")]
pub mod cache;
pub mod conformal;
pub mod dataset;
pub mod eval;
pub mod residuals;
#[cfg(feature = "rnn")]
pub mod rnn;
pub mod shipped;
pub mod trajectory;

pub use adaptive::AdaptiveRegions;
pub use conformal::{Calibration, CalibrationSpec, RegionRule, ScoreTable};
pub use dataset::{DataSet, Layout, Split};
pub use eval::calibrate_scene;
pub use residuals::{ErrorPath, ResidualBank};
#[cfg(feature = "rnn")]
pub use rnn::{RnnConfig, RnnPredictor, TrainOptions, TrainProgress};
pub use trajectory::{Trajectory, TrajectoryModel, world_trajectories};

use nalgebra::Point2;

/// Which recurrent cell.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RnnKind {
    /// Long short-term memory.
    Lstm,
    /// Gated recurrent unit.
    Gru,
}

impl RnnKind {
    /// `lstm` or `gru`.
    pub fn name(&self) -> &'static str {
        match self {
            RnnKind::Lstm => "lstm",
            RnnKind::Gru => "gru",
        }
    }
}

/// Radii calibrated with the weights (normalised rule at the scene's δ on its D_cal).
#[derive(Debug, Clone, PartialEq)]
pub struct ShippedCalibration {
    /// The rule.
    pub rule: RegionRule,
    /// δ.
    pub delta: f64,
    /// Calibration trajectories K.
    pub size: usize,
    /// One calibration per target (static targets: zero radii).
    pub targets: Vec<Calibration>,
}

/// Why a prediction could not be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PredictError {
    /// No observation yet.
    #[error("target {target}: empty history")]
    EmptyHistory {
        /// Target index.
        target: usize,
    },
    /// An observation is NaN or infinite.
    #[error("target {target}: observation {index} is not finite ({x}, {y})")]
    NotFinite {
        /// Target index.
        target: usize,
        /// Index of the bad observation in the history.
        index: usize,
        /// Its x.
        x: f64,
        /// Its y.
        y: f64,
    },
    /// The history is longer than the predictor was built for.
    #[error("target {target}: history of {len} steps exceeds the supported {max}")]
    TooLong {
        /// Target index.
        target: usize,
        /// History length.
        len: usize,
        /// Supported maximum.
        max: usize,
    },
    /// Other predictor-specific failure (horizon, targets, …).
    #[error("{0}")]
    Model(String),
    /// A weights file is missing, unreadable or does not fit the model.
    #[error("weights {path}: {why}")]
    Weights {
        /// The file (or embedded copy) concerned.
        path: String,
        /// What is wrong.
        why: String,
    },
    /// A data-set file is malformed.
    #[error("{origin}:{line}: {why}")]
    Data {
        /// The file.
        origin: String,
        /// 1-based line (0: the whole file).
        line: usize,
        /// What is wrong.
        why: String,
    },
    /// A file could not be read or written.
    #[error("{path}: {why}")]
    Io {
        /// The file.
        path: String,
        /// The operating system's reason.
        why: String,
    },
    /// Training was interrupted before it finished (nothing was written).
    #[error("training interrupted")]
    Interrupted,
}

/// Checks a history for emptiness and non-finite values.
pub fn check_history(target: usize, history: &[Point2<f64>]) -> Result<(), PredictError> {
    if history.is_empty() {
        return Err(PredictError::EmptyHistory { target });
    }
    if let Some((index, p)) = history
        .iter()
        .enumerate()
        .find(|(_, p)| !(p.x.is_finite() && p.y.is_finite()))
    {
        return Err(PredictError::NotFinite {
            target,
            index,
            x: p.x,
            y: p.y,
        });
    }
    Ok(())
}

/// A trajectory predictor Υ_m: from the history `Y_0:t` of target `m` (one position per step,
/// oldest first) to the next `horizon` positions `Ŷ_{t+1..t+H}`.
pub trait Predictor: Send + Sync {
    /// Short name (`cv`, `lstm`, `gru`, `oracle`).
    fn name(&self) -> &str;

    /// Predicts the next `horizon` positions of target `target`.
    fn predict(
        &self,
        target: usize,
        history: &[Point2<f64>],
        horizon: usize,
    ) -> Result<Vec<Point2<f64>>, PredictError>;

    /// Predicts from many histories of target `target` at once (batched models override this;
    /// calibration and evaluation call it with thousands of histories).
    fn predict_batch(
        &self,
        target: usize,
        histories: &[&[Point2<f64>]],
        horizon: usize,
    ) -> Result<Vec<Vec<Point2<f64>>>, PredictError> {
        histories
            .iter()
            .map(|h| self.predict(target, h, horizon))
            .collect()
    }
}

/// Constant velocity: the mean velocity over the last few steps, extrapolated.
#[derive(Debug, Clone, Copy)]
pub struct ConstantVelocity {
    /// Number of past steps averaged for the velocity.
    pub window: usize,
}

impl Default for ConstantVelocity {
    fn default() -> Self {
        ConstantVelocity { window: 3 }
    }
}

impl Predictor for ConstantVelocity {
    fn name(&self) -> &str {
        "cv"
    }

    fn predict(
        &self,
        target: usize,
        history: &[Point2<f64>],
        horizon: usize,
    ) -> Result<Vec<Point2<f64>>, PredictError> {
        check_history(target, history)?;
        let last = history[history.len() - 1];
        let back = self.window.min(history.len() - 1);
        let v = if back == 0 {
            nalgebra::Vector2::zeros()
        } else {
            (last - history[history.len() - 1 - back]) / back as f64
        };
        Ok((1..=horizon).map(|h| last + v * h as f64).collect())
    }
}

/// The NTP predictor: targets stay where they were last seen.
#[derive(Debug, Clone, Copy, Default)]
pub struct Frozen;

impl Predictor for Frozen {
    fn name(&self) -> &str {
        "frozen"
    }

    fn predict(
        &self,
        target: usize,
        history: &[Point2<f64>],
        horizon: usize,
    ) -> Result<Vec<Point2<f64>>, PredictError> {
        check_history(target, history)?;
        Ok(vec![history[history.len() - 1]; horizon])
    }
}

/// The clairvoyant predictor: returns the true future (for the CS baseline and tests).
#[derive(Debug, Clone)]
pub struct Oracle {
    truth: Vec<Trajectory>,
}

impl Oracle {
    /// An oracle over the true trajectories of every target.
    pub fn new(truth: Vec<Trajectory>) -> Oracle {
        Oracle { truth }
    }
}

impl Predictor for Oracle {
    fn name(&self) -> &str {
        "oracle"
    }

    fn predict(
        &self,
        target: usize,
        history: &[Point2<f64>],
        horizon: usize,
    ) -> Result<Vec<Point2<f64>>, PredictError> {
        check_history(target, history)?;
        let truth = self.truth.get(target).ok_or_else(|| {
            PredictError::Model(format!("oracle has no trajectory for target {target}"))
        })?;
        let now = history.len() - 1;
        let last = *truth.last().unwrap_or(&history[now]);
        Ok((1..=horizon)
            .map(|h| truth.get(now + h).copied().unwrap_or(last))
            .collect())
    }
}

/// What the planner knows of one target's future: predicted positions Ŷ, conformal radii G
/// (both at steps `t+1..t+H`) and the maximum observed speed v*.
#[derive(Debug, Clone, PartialEq)]
pub struct Forecast {
    /// The last observed position (the prediction's origin, step `t`).
    pub origin: Point2<f64>,
    /// Predicted positions, one per future step.
    pub path: Vec<Point2<f64>>,
    /// Conformal radii, one per future step (may be +∞ when calibration is too small).
    pub radius: Vec<f64>,
    /// Maximum historical speed v*_m(t), m/s.
    pub max_speed: f64,
    /// Error paths of the predictor on calibration trajectories, inside these radii at every
    /// step (one point per future step; see [`residuals`]). When not empty, Eval's sampled
    /// worlds of this target deviate from `path` by one of these instead of a disc offset.
    /// They are kept in a forecast's track frame and turned by `heading` into this one's.
    pub residuals: Vec<ErrorPath>,
    /// Unit direction of this forecast's first move ([`residuals::heading`]; +x when it does
    /// not move): the along-track axis that `residuals` are turned onto.
    pub heading: nalgebra::Vector2<f64>,
}

/// Maximum speed seen along a history sampled at `dt`.
pub fn max_observed_speed(history: &[Point2<f64>], dt: f64) -> f64 {
    max_observed_speed_over(history, dt, 1)
}

/// Maximum speed seen along a history sampled at `dt`, each speed measured over `baseline`
/// steps (displacement between samples `baseline` steps apart): a one-step mocap bump moves
/// it by 1/`baseline` as much. A history shorter than the baseline uses its whole length.
pub fn max_observed_speed_over(history: &[Point2<f64>], dt: f64, baseline: usize) -> f64 {
    let span = baseline.max(1).min(history.len().saturating_sub(1));
    if span == 0 {
        return 0.0;
    }
    history
        .windows(span + 1)
        .map(|w| (w[span] - w[0]).norm() / (span as f64 * dt))
        .fold(0.0, f64::max)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn speeds_over_a_baseline_damp_one_step_bumps() {
        // 0.1 m per 0.5 s step with one 0.3 m bump.
        let mut h: Vec<Point2<f64>> = (0..10).map(|k| Point2::new(0.1 * k as f64, 0.0)).collect();
        for p in &mut h[5..] {
            p.x += 0.2;
        }
        assert!((max_observed_speed(&h, 0.5) - 0.6).abs() < 1e-12);
        assert!((max_observed_speed_over(&h, 0.5, 2) - 0.4).abs() < 1e-12);
        assert!((max_observed_speed_over(&h, 0.5, 4) - 0.3).abs() < 1e-12);
        assert_eq!(max_observed_speed_over(&h[..1], 0.5, 2), 0.0);
        assert!((max_observed_speed_over(&h[..2], 0.5, 4) - 0.2).abs() < 1e-12);
    }

    #[test]
    fn constant_velocity_extrapolates() {
        let h: Vec<Point2<f64>> = (0..5)
            .map(|k| Point2::new(k as f64, 2.0 * k as f64))
            .collect();
        let p = ConstantVelocity::default()
            .predict(0, &h, 3)
            .expect("valid history");
        assert_eq!(
            p,
            vec![
                Point2::new(5.0, 10.0),
                Point2::new(6.0, 12.0),
                Point2::new(7.0, 14.0)
            ]
        );
    }

    #[test]
    fn bad_histories_are_errors() {
        let cv = ConstantVelocity::default();
        assert_eq!(
            cv.predict(2, &[], 3),
            Err(PredictError::EmptyHistory { target: 2 })
        );
        let err = cv
            .predict(1, &[Point2::new(0.0, 0.0), Point2::new(f64::NAN, 1.0)], 3)
            .unwrap_err();
        assert!(
            err.to_string().contains("observation 1 is not finite"),
            "{err}"
        );
    }
}
