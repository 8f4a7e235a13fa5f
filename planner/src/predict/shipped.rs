//! Trained weights shipped for the embedded scenes and the choice of a scene's predictor.
//!
//! `planner/weights/<scene>/<kind>.safetensors` (kind `lstm` or `gru`) holds one network per
//! moving target and the normalised radii calibrated at the scene's δ on its D_cal (K = 1000),
//! so that `umbrella run` neither trains nor recalibrates on start-up. The files are compiled
//! into the library; `umbrella predict train --scene NAME` regenerates them (rebuild to embed).

use std::path::{Path, PathBuf};

#[cfg(feature = "rnn")]
use super::rnn::RnnPredictor;
use super::{
    Calibration, ConstantVelocity, PredictError, Predictor, RegionRule, RnnKind, ShippedCalibration,
};
use crate::scene::Scenario;

/// Where the weights live, relative to the repository root.
pub const WEIGHTS_DIR: &str = "planner/weights";

#[cfg(feature = "rnn")]
macro_rules! shipped {
    ($($scene:literal),* $(,)?) => {
        &[$(
            ($scene, RnnKind::Lstm, include_bytes!(concat!("../../weights/", $scene, "/lstm.safetensors")) as &[u8]),
            ($scene, RnnKind::Gru, include_bytes!(concat!("../../weights/", $scene, "/gru.safetensors")) as &[u8]),
        )*]
    };
}

/// `(scene, kind, safetensors bytes)` of every shipped model.
#[cfg(feature = "rnn")]
pub const SHIPPED: &[(&str, RnnKind, &[u8])] = shipped!("scene-1", "scene-2", "city", "lab");

/// The path of a weights file under `dir`.
pub fn weights_path(dir: &Path, scene: &str, kind: RnnKind) -> PathBuf {
    dir.join(scene).join(format!("{}.safetensors", kind.name()))
}

/// The shipped model of `kind` for `scenario`: `None` when nothing is shipped under its name,
/// an error when the shipped weights do not fit it (a modified scene with the same name).
#[cfg(feature = "rnn")]
pub fn shipped_predictor(
    scenario: &Scenario,
    kind: RnnKind,
) -> Option<Result<RnnPredictor, PredictError>> {
    SHIPPED
        .iter()
        .find(|(s, k, _)| *s == scenario.name && *k == kind)
        .map(|(s, k, bytes)| {
            let origin = format!("{WEIGHTS_DIR}/{s}/{}.safetensors (embedded)", k.name());
            RnnPredictor::from_safetensors(bytes, &origin, scenario)
        })
}

/// Which predictor to use.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PredictorChoice {
    /// Constant velocity.
    Cv,
    /// A recurrent network.
    Rnn(RnnKind),
}

/// A predictor name that is not `lstm`, `gru` or `cv`.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown predictor `{0}` (expected lstm, gru or cv)")]
pub struct UnknownPredictor(pub String);

impl std::str::FromStr for PredictorChoice {
    type Err = UnknownPredictor;

    fn from_str(s: &str) -> Result<Self, UnknownPredictor> {
        match s {
            "cv" => Ok(PredictorChoice::Cv),
            "lstm" => Ok(PredictorChoice::Rnn(RnnKind::Lstm)),
            "gru" => Ok(PredictorChoice::Rnn(RnnKind::Gru)),
            other => Err(UnknownPredictor(other.to_string())),
        }
    }
}

/// A predictor chosen for a scene, with where it came from and its stored calibration.
pub struct Selected {
    /// The predictor.
    pub predictor: Box<dyn Predictor>,
    /// One line saying which predictor and why, for the user.
    pub description: String,
    stored: Option<ShippedCalibration>,
}

impl std::fmt::Debug for Selected {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Selected")
            .field("description", &self.description)
            .finish_non_exhaustive()
    }
}

impl Selected {
    /// The stored calibration if it was made for `rule`, `delta` and `size` (else the caller
    /// must calibrate).
    pub fn calibration_for(
        &self,
        rule: RegionRule,
        delta: f64,
        size: usize,
    ) -> Option<Vec<Calibration>> {
        self.stored
            .as_ref()
            .filter(|c| c.rule == rule && c.delta == delta && c.size == size)
            .map(|c| c.targets.clone())
    }
}

/// Chooses the predictor of `scenario`: `choice` (default: `lstm` when shipped weights fit the
/// scene, else `cv`), loading weights from `weights_dir` when given, else the shipped copies.
/// Targets the scene gives no motion model are predicted by constant velocity whatever the
/// choice, and the description says so.
pub fn select(
    scenario: &Scenario,
    choice: Option<PredictorChoice>,
    weights_dir: Option<&Path>,
) -> Result<Selected, PredictError> {
    let mut selected = select_for_models(scenario, choice, weights_dir)?;
    let no_model: Vec<bool> = scenario
        .targets
        .iter()
        .map(|t| t.has_unknown_motion())
        .collect();
    if no_model.iter().any(|&u| u) {
        let names: Vec<&str> = scenario
            .targets
            .iter()
            .filter(|t| t.has_unknown_motion())
            .map(|t| t.name.as_str())
            .collect();
        selected.description.push_str(&format!(
            "; constant velocity with worst-case regions for {} (no motion model in the scene)",
            names.join(", ")
        ));
        selected.predictor = Box::new(ModelessAsCv {
            main: selected.predictor,
            cv: ConstantVelocity::default(),
            no_model,
        });
    }
    Ok(selected)
}

/// A predictor that hands targets without a motion model to constant velocity.
struct ModelessAsCv {
    main: Box<dyn Predictor>,
    cv: ConstantVelocity,
    no_model: Vec<bool>,
}

impl ModelessAsCv {
    fn for_target(&self, target: usize) -> &dyn Predictor {
        if self.no_model.get(target).copied().unwrap_or(false) {
            &self.cv
        } else {
            self.main.as_ref()
        }
    }
}

impl Predictor for ModelessAsCv {
    fn name(&self) -> &str {
        self.main.name()
    }

    fn predict(
        &self,
        target: usize,
        history: &[nalgebra::Point2<f64>],
        horizon: usize,
    ) -> Result<Vec<nalgebra::Point2<f64>>, PredictError> {
        self.for_target(target).predict(target, history, horizon)
    }

    fn predict_batch(
        &self,
        target: usize,
        histories: &[&[nalgebra::Point2<f64>]],
        horizon: usize,
    ) -> Result<Vec<Vec<nalgebra::Point2<f64>>>, PredictError> {
        self.for_target(target)
            .predict_batch(target, histories, horizon)
    }
}

/// [`select`] for the targets with a motion model.
fn select_for_models(
    scenario: &Scenario,
    choice: Option<PredictorChoice>,
    weights_dir: Option<&Path>,
) -> Result<Selected, PredictError> {
    let cv = |why: &str| Selected {
        predictor: Box::new(ConstantVelocity::default()),
        description: format!("predictor: cv (constant velocity{why})"),
        stored: None,
    };
    let kind = match choice {
        Some(PredictorChoice::Cv) => return Ok(cv("")),
        Some(PredictorChoice::Rnn(k)) => k,
        None => RnnKind::Lstm,
    };
    #[cfg(not(feature = "rnn"))]
    {
        let _ = (scenario, weights_dir);
        match choice {
            None => Ok(cv("; this build has no recurrent networks")),
            Some(_) => Err(PredictError::Model(format!(
                "{} predictor: this build has no recurrent networks (build the planner with \
                 its `rnn` feature, on by default)",
                kind.name()
            ))),
        }
    }
    #[cfg(feature = "rnn")]
    select_rnn(scenario, choice, kind, weights_dir, cv)
}

/// [`select`] for a recurrent `kind` (`choice` as given to it, `cv` its fallback).
#[cfg(feature = "rnn")]
fn select_rnn(
    scenario: &Scenario,
    choice: Option<PredictorChoice>,
    kind: RnnKind,
    weights_dir: Option<&Path>,
    cv: impl Fn(&str) -> Selected,
) -> Result<Selected, PredictError> {
    let (loaded, source) = match weights_dir {
        Some(dir) => {
            let path = weights_path(dir, &scenario.name, kind);
            (
                Some(RnnPredictor::load(&path, scenario)),
                path.display().to_string(),
            )
        }
        None => (
            shipped_predictor(scenario, kind),
            "shipped weights".to_string(),
        ),
    };
    let model = match (loaded, choice) {
        (Some(Ok(m)), _) => m,
        (Some(Err(e)), Some(_)) => return Err(e),
        (Some(Err(_)), None) => {
            return Ok(cv(&format!(
                "; the shipped {} weights do not fit this scene",
                kind.name()
            )));
        }
        (None, Some(_)) => {
            return Err(PredictError::Weights {
                path: weights_path(Path::new(WEIGHTS_DIR), &scenario.name, kind)
                    .display()
                    .to_string(),
                why: format!(
                    "no {} weights are shipped for scene `{}` (train them with `umbrella \
                     predict train --scene {}` and pass --weights DIR)",
                    kind.name(),
                    scenario.name,
                    scenario.name
                ),
            });
        }
        (None, None) => return Ok(cv(&format!("; no weights shipped for `{}`", scenario.name))),
    };
    let stored = model.shipped_calibration().cloned();
    Ok(Selected {
        description: format!(
            "predictor: {} ({source}{})",
            kind.name(),
            if stored.is_some() {
                ", calibrated radii loaded"
            } else {
                ""
            }
        ),
        predictor: Box::new(model),
        stored,
    })
}
