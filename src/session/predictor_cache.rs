//! Trained predictors for scenes without shipped weights: the first `run`, `plan`, `bridge` or
//! `compare` on such a scene trains the network it needs once (a progress bar, then how long
//! it took), calibrates its regions, and keeps it in the user's cache directory, keyed by a
//! hash of what the training depends on (the targets' motion models, the time layout, δ and
//! the training settings). Later runs load it from there.
//!
//! Where: `$UMBRELLA_CACHE_DIR`, else the platform's cache directory (`~/.cache/umbrella` on
//! Linux), under `predictors/<key>/<scene>/<kind>.safetensors`, the layout `--weights DIR`
//! reads (`--weights` skips the cache). `predict train --cache` fills the entry a scene's runs
//! read, e.g. from a bag. `UMBRELLA_TRAINING=tiny` trains a tiny network instead (seconds; for
//! tests and quick looks), cached under its own key.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, anyhow, bail};
use indicatif::{ProgressBar, ProgressStyle};
use planner::predict::dataset::DATASET_SIZE;
use planner::predict::shipped::{PredictorChoice, select, weights_path};
use planner::predict::{
    Layout, PredictError, RegionRule, RnnKind, ShippedCalibration, TrainOptions, calibrate_scene,
};
use planner::scene::Scenario;

/// The training settings: the shipped ones, or tiny with `UMBRELLA_TRAINING=tiny`.
fn training(kind: RnnKind) -> Result<TrainOptions> {
    match std::env::var("UMBRELLA_TRAINING").as_deref() {
        Err(_) | Ok("") | Ok("shipped") => Ok(TrainOptions::shipped(kind)),
        Ok("tiny") => Ok(TrainOptions::tiny(kind)),
        Ok(other) => bail!("UMBRELLA_TRAINING={other}: expected `shipped` or `tiny`"),
    }
}

/// The cache's root directory.
fn root() -> Result<PathBuf> {
    if let Some(dir) = std::env::var_os("UMBRELLA_CACHE_DIR").filter(|d| !d.is_empty()) {
        return Ok(PathBuf::from(dir));
    }
    dirs::cache_dir()
        .map(|d| d.join("umbrella"))
        .ok_or_else(|| anyhow!("no cache directory on this platform; set UMBRELLA_CACHE_DIR"))
}

/// 64-bit FNV-1a of `text`.
fn fnv1a(text: &str) -> u64 {
    text.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    })
}

/// The directory the models of `scenario` trained with `opts` are cached under (a
/// `--weights` directory).
fn cache_dir(scenario: &Scenario, opts: &TrainOptions) -> Result<PathBuf> {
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

/// The cache entry (a `--weights` directory) that runs of `scenario` read.
pub(crate) fn cache_entry(scenario: &Scenario) -> Result<PathBuf> {
    cache_dir(scenario, &training(RnnKind::Lstm)?)
}

/// The kinds of network `choice` needs for `scenario`, if any has to come from the cache:
/// none for `cv`, for a scene without moving targets, or when shipped weights fit the scene.
fn needs_training(scenario: &Scenario, kind: RnnKind) -> bool {
    scenario.targets.iter().any(|t| t.moves_by_model())
        && select(scenario, Some(PredictorChoice::Rnn(kind)), None).is_err()
}

/// The `--weights` directory holding networks of every kind in `kinds` for `scenario`, training
/// and caching those missing; `None` when shipped weights serve (or nothing recurrent is
/// needed). `quiet` hides the progress bar (JSON output); the notes go to stderr.
pub(crate) fn weights_for(
    scenario: &Scenario,
    kinds: &[RnnKind],
    quiet: bool,
) -> Result<Option<PathBuf>> {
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
        let path = weights_path(&dir, &scenario.name, kind);
        if path.exists() {
            continue;
        }
        train_into(scenario, &training(kind)?, &dir, quiet).with_context(|| {
            format!(
                "training the {} predictor of `{}`",
                kind.name(),
                scenario.name
            )
        })?;
    }
    Ok(Some(dir))
}

/// The kinds a predictor choice needs (`None`: the default, an LSTM).
pub(crate) fn kinds_of(choice: Option<PredictorChoice>) -> Vec<RnnKind> {
    match choice {
        Some(PredictorChoice::Cv) => Vec::new(),
        Some(PredictorChoice::Rnn(k)) => vec![k],
        None => vec![RnnKind::Lstm],
    }
}

/// Trains `opts.kind` for `scenario`, calibrates it and saves it under `dir`.
fn train_into(scenario: &Scenario, opts: &TrainOptions, dir: &Path, quiet: bool) -> Result<()> {
    let bar = if quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(0)
    };
    bar.set_style(
        ProgressStyle::with_template(
            "{prefix} [{bar:30}] {pos}/{len} steps ({elapsed}, eta {eta})",
        )
        .map_err(|e| anyhow!("{e}"))?,
    );
    let why = match planner::predict::shipped::shipped_predictor(scenario, opts.kind) {
        Some(_) => "the shipped weights do not fit this version of",
        None => "no weights are shipped for",
    };
    eprintln!(
        "predictor: {} {why} scene `{}`; training one now (once: it is cached in {})",
        opts.kind.name(),
        scenario.name,
        dir.display()
    );
    let started = Instant::now();
    let trained =
        planner::predict::rnn::train_scene(scenario, opts, super::interrupt::flag(), &mut |p| {
            bar.set_length(p.steps as u64);
            bar.set_position(p.step as u64);
            bar.set_prefix(format!(
                "{} target {} ({}/{})",
                opts.kind.name(),
                p.target,
                p.target_index + 1,
                p.targets
            ));
        });
    bar.finish_and_clear();
    let mut model = match trained {
        Err(PredictError::Interrupted) => bail!("interrupted: nothing was cached"),
        other => other?,
    };
    let train_s = started.elapsed().as_secs_f64();
    let horizon = Layout::for_scenario(scenario).horizon;
    let targets = calibrate_scene(
        scenario,
        &model,
        RegionRule::Normalized,
        DATASET_SIZE,
        horizon,
    )?;
    model.set_calibration(ShippedCalibration {
        rule: RegionRule::Normalized,
        delta: scenario.params.delta,
        size: DATASET_SIZE,
        targets,
    });
    let path = weights_path(dir, &scenario.name, opts.kind);
    model.save(&path, &scenario.name)?;
    eprintln!(
        "predictor: trained {} for `{}` in {train_s:.1} s, calibrated in {:.1} s → {}",
        opts.kind.name(),
        scenario.name,
        started.elapsed().as_secs_f64() - train_s,
        path.display()
    );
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
