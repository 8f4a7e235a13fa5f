//! Trained predictors for scenes without shipped weights: the first run that needs a network
//! for such a scene trains it once, calibrates its regions, and keeps it in the user's cache
//! directory, keyed by a hash of what the training depends on (the targets' motion models, the
//! time layout, δ and the training settings). Later runs load it from there.
//!
//! Where: `$UMBRELLA_CACHE_DIR`, else the platform's cache directory (`~/.cache/umbrella` on
//! Linux), under `predictors/<key>/<scene>/<kind>.safetensors`, the layout of a weights
//! directory ([`super::shipped::weights_path`]). `UMBRELLA_TRAINING=tiny` trains a tiny network
//! instead (seconds; for tests and quick looks), cached under its own key.
//!
//! The policy lives here; a caller only asks for a predictor ([`weights_for`]) and shows the
//! [`CacheEvent`]s it is told (the CLI draws a progress bar).

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use super::dataset::DATASET_SIZE;
use super::rnn::{TrainOptions, TrainProgress, train_scene};
use super::shipped::{PredictorChoice, select, shipped_predictor, weights_path};
use super::{Layout, PredictError, RegionRule, RnnKind, ShippedCalibration, calibrate_scene};
use crate::scene::Scenario;

/// Why a cached predictor could not be had.
#[derive(Debug, thiserror::Error)]
pub enum CacheError {
    /// `UMBRELLA_TRAINING` names no training setting.
    #[error("UMBRELLA_TRAINING={0}: expected `shipped` or `tiny`")]
    TrainingSetting(String),
    /// Neither `UMBRELLA_CACHE_DIR` nor a platform cache directory.
    #[error("no cache directory on this platform; set UMBRELLA_CACHE_DIR")]
    NoCacheDir,
    /// Stopped (Ctrl-C) while training.
    #[error("interrupted: nothing was cached")]
    Interrupted,
    /// Training, calibrating or saving failed.
    #[error("training the {kind} predictor of `{scene}`: {source}")]
    Training {
        /// `lstm` or `gru`.
        kind: &'static str,
        /// The scene.
        scene: String,
        /// What failed.
        #[source]
        source: PredictError,
    },
}

/// What [`weights_for`] reports while it works.
#[derive(Debug)]
pub enum CacheEvent<'a> {
    /// A network is trained now.
    Training {
        /// Its kind.
        kind: RnnKind,
        /// Why: no weights are shipped for the scene, or the shipped ones do not fit it.
        reason: &'static str,
        /// The cache entry it goes to.
        dir: &'a Path,
    },
    /// A training step.
    Progress(&'a TrainProgress),
    /// The network is trained, calibrated and saved.
    Trained {
        /// Its kind.
        kind: RnnKind,
        /// Where it was saved.
        path: &'a Path,
        /// Training time, s.
        train_s: f64,
        /// Calibration time, s.
        calibrate_s: f64,
    },
}

/// The training settings: the shipped ones, or tiny with `UMBRELLA_TRAINING=tiny`.
pub fn training_options(kind: RnnKind) -> Result<TrainOptions, CacheError> {
    match std::env::var("UMBRELLA_TRAINING").as_deref() {
        Err(_) | Ok("") | Ok("shipped") => Ok(TrainOptions::shipped(kind)),
        Ok("tiny") => Ok(TrainOptions::tiny(kind)),
        Ok(other) => Err(CacheError::TrainingSetting(other.to_string())),
    }
}

/// The cache's root directory.
fn root() -> Result<PathBuf, CacheError> {
    if let Some(dir) = std::env::var_os("UMBRELLA_CACHE_DIR").filter(|d| !d.is_empty()) {
        return Ok(PathBuf::from(dir));
    }
    dirs::cache_dir()
        .map(|d| d.join("umbrella"))
        .ok_or(CacheError::NoCacheDir)
}

/// 64-bit FNV-1a of `text`.
fn fnv1a(text: &str) -> u64 {
    text.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    })
}

/// The directory the models of `scenario` trained with `opts` are cached under (a weights
/// directory).
fn cache_dir(scenario: &Scenario, opts: &TrainOptions) -> Result<PathBuf, CacheError> {
    let motion: Vec<String> = scenario
        .targets
        .iter()
        .map(|t| format!("{}:{:?}", t.name, t.motion))
        .collect();
    let p = &scenario.params;
    let what = format!(
        "v1|{motion:?}|dt={}|h={}|delta={}|{:?}|{:?}",
        p.dt,
        p.horizon,
        p.delta,
        Layout::for_scenario(scenario),
        TrainOptions {
            kind: RnnKind::Lstm,
            ..opts.clone()
        }
    );
    Ok(root()?
        .join("predictors")
        .join(format!("{:016x}", fnv1a(&what))))
}

/// The cache entry (a weights directory) that runs of `scenario` read.
pub fn cache_entry(scenario: &Scenario) -> Result<PathBuf, CacheError> {
    cache_dir(scenario, &training_options(RnnKind::Lstm)?)
}

/// Whether a network of `kind` for `scenario` has to come from the cache: the scene has a
/// target with a motion model, and no shipped weights fit it.
pub fn needs_training(scenario: &Scenario, kind: RnnKind) -> bool {
    scenario.targets.iter().any(|t| t.moves_by_model())
        && select(scenario, Some(PredictorChoice::Rnn(kind)), None).is_err()
}

/// The kinds a predictor choice needs (`None`: the default, an LSTM).
pub fn kinds_of(choice: Option<PredictorChoice>) -> Vec<RnnKind> {
    match choice {
        Some(PredictorChoice::Cv) => Vec::new(),
        Some(PredictorChoice::Rnn(k)) => vec![k],
        None => vec![RnnKind::Lstm],
    }
}

/// The weights directory holding networks of every kind in `kinds` for `scenario`, training
/// and caching those missing; `None` when shipped weights serve (or nothing recurrent is
/// needed). Training stops at its next step once `stop` is raised.
pub fn weights_for(
    scenario: &Scenario,
    kinds: &[RnnKind],
    stop: &AtomicBool,
    events: &mut dyn FnMut(CacheEvent<'_>),
) -> Result<Option<PathBuf>, CacheError> {
    let kinds: Vec<RnnKind> = kinds
        .iter()
        .copied()
        .filter(|&k| needs_training(scenario, k))
        .collect();
    if kinds.is_empty() {
        return Ok(None);
    }
    let dir = cache_entry(scenario)?;
    for kind in kinds {
        if !weights_path(&dir, &scenario.name, kind).exists() {
            train_into(scenario, &training_options(kind)?, &dir, stop, events)?;
        }
    }
    Ok(Some(dir))
}

/// Trains `opts.kind` for `scenario`, calibrates it and saves it under `dir`.
fn train_into(
    scenario: &Scenario,
    opts: &TrainOptions,
    dir: &Path,
    stop: &AtomicBool,
    events: &mut dyn FnMut(CacheEvent<'_>),
) -> Result<(), CacheError> {
    let failed = |source: PredictError| CacheError::Training {
        kind: opts.kind.name(),
        scene: scenario.name.clone(),
        source,
    };
    let reason = match shipped_predictor(scenario, opts.kind) {
        Some(_) => "the shipped weights do not fit this version of",
        None => "no weights are shipped for",
    };
    events(CacheEvent::Training {
        kind: opts.kind,
        reason,
        dir,
    });
    let started = Instant::now();
    let mut model = match train_scene(scenario, opts, stop, &mut |p| {
        events(CacheEvent::Progress(p))
    }) {
        Err(PredictError::Interrupted) => return Err(CacheError::Interrupted),
        other => other.map_err(failed)?,
    };
    let train_s = started.elapsed().as_secs_f64();
    let horizon = Layout::for_scenario(scenario).horizon;
    let targets = calibrate_scene(
        scenario,
        &model,
        RegionRule::Normalized,
        DATASET_SIZE,
        horizon,
    )
    .map_err(failed)?;
    model.set_calibration(ShippedCalibration {
        rule: RegionRule::Normalized,
        delta: scenario.params.delta,
        size: DATASET_SIZE,
        targets,
    });
    let path = weights_path(dir, &scenario.name, opts.kind);
    model.save(&path, &scenario.name).map_err(failed)?;
    events(CacheEvent::Trained {
        kind: opts.kind,
        path: &path,
        train_s,
        calibrate_s: started.elapsed().as_secs_f64() - train_s,
    });
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_key_follows_the_motion_models_and_the_training() {
        let a = Scenario::load("lab").unwrap();
        let mut b = a.clone();
        let shipped = TrainOptions::shipped(RnnKind::Lstm);
        assert_eq!(
            cache_dir(&a, &shipped).unwrap(),
            cache_dir(&b, &shipped).unwrap()
        );
        let gru = TrainOptions::shipped(RnnKind::Gru);
        assert_eq!(
            cache_dir(&a, &shipped).unwrap(),
            cache_dir(&a, &gru).unwrap(),
            "both kinds share a directory"
        );
        assert_ne!(
            cache_dir(&a, &shipped).unwrap(),
            cache_dir(&a, &TrainOptions::tiny(RnnKind::Lstm)).unwrap()
        );
        b.params.delta *= 0.5;
        assert_ne!(
            cache_dir(&a, &shipped).unwrap(),
            cache_dir(&b, &shipped).unwrap()
        );
        assert!(
            !needs_training(&a, RnnKind::Lstm),
            "lab has shipped weights"
        );
    }
}
