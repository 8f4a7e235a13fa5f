//! Trained predictors for scenes without shipped weights, as the CLI shows them: the cache and
//! its policy are the planner's ([`planner::predict::cache`]); this module draws the training's
//! progress bar and says, on stderr, what is trained, why, and where it is kept. `--weights
//! DIR` skips the cache; `predict train --cache` fills the entry a scene's runs read.

use std::path::PathBuf;

use anyhow::{Result, anyhow};
use indicatif::{ProgressBar, ProgressStyle};
use planner::predict::RnnKind;
use planner::predict::cache::{self, CacheEvent};
use planner::scene::Scenario;

pub(crate) use planner::predict::cache::{cache_entry, kinds_of};

/// The weights directory holding networks of every kind in `kinds` for `scenario`, training
/// and caching those missing (Ctrl-C stops the training, caching nothing); `None` when shipped
/// weights serve. `quiet` hides the progress bar (JSON output); the notes go to stderr.
pub(crate) fn weights_for(
    scenario: &Scenario,
    kinds: &[RnnKind],
    quiet: bool,
) -> Result<Option<PathBuf>> {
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
    // The kind being trained, for the bar's prefix.
    let mut training = RnnKind::Lstm;
    let found =
        cache::weights_for(
            scenario,
            kinds,
            super::interrupt::flag(),
            &mut |event| match event {
                CacheEvent::Training { kind, reason, dir } => {
                    training = kind;
                    eprintln!(
                        "predictor: {} {reason} scene `{}`; training one now (once: it is cached \
                     in {})",
                        kind.name(),
                        scenario.name,
                        dir.display()
                    );
                }
                CacheEvent::Progress(p) => {
                    bar.set_length(p.steps as u64);
                    bar.set_position(p.step as u64);
                    bar.set_prefix(format!(
                        "{} target {} ({}/{})",
                        training.name(),
                        p.target,
                        p.target_index + 1,
                        p.targets
                    ));
                }
                CacheEvent::Trained {
                    kind,
                    path,
                    train_s,
                    calibrate_s,
                } => {
                    bar.finish_and_clear();
                    eprintln!(
                        "predictor: trained {} for `{}` in {train_s:.1} s, calibrated in \
                     {calibrate_s:.1} s → {}",
                        kind.name(),
                        scenario.name,
                        path.display()
                    );
                }
            },
        );
    bar.finish_and_clear();
    Ok(found?)
}
