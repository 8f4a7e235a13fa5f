//! The online loop as every command runs it (`umbrella run`, `umbrella bridge …`, `umbrella
//! replay`): recorded to `run.mcap` (and optionally a ROS 1 bag), under a progress bar, ended
//! cleanly by Ctrl-C.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context, Result, anyhow};
use indicatif::{ProgressBar, ProgressStyle};
use planner::online::{Link, OnlinePlanner, Progress, RunReport};
use planner::record::{RecordStats, RecordingLink, meta};
use planner::scene::Scenario;
use ros1_bridge::bag::{BagRecordOptions, BagStats};
use ros1_bridge::{BagRecorder, BagRecordingLink};

use super::live_view::LiveView;

/// The progress bar of a run (simulated or live).
pub(crate) const RUN_BAR: &str = "{spinner} t = {msg} [{bar:30}] {pos}/{len} subtasks done";
/// The progress bar of a replay.
pub(crate) const REPLAY_BAR: &str = "{spinner} replay t = {msg} [{bar:30}] {pos}/{len} subtasks";

/// A progress bar for the online loop in the style `template` (see [`RUN_BAR`],
/// [`REPLAY_BAR`]); hidden with `--json`.
pub(crate) fn loop_progress_bar(json: bool, template: &str) -> Result<ProgressBar> {
    let bar = if json {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(0)
    };
    bar.set_style(ProgressStyle::with_template(template).map_err(|e| anyhow!("{e}"))?);
    Ok(bar)
}

/// Prints a notice above `bar` on a terminal, else (and with `--json`) to stderr.
pub(crate) fn notice(bar: &ProgressBar, message: &str) {
    if bar.is_hidden() {
        eprintln!("{message}");
    } else {
        bar.println(message);
    }
}

/// Where a run is recorded: `dir/run.mcap` (`dir` is created) with `metadata`, and with
/// `foxglove` (an address, see [`LiveView`]) also served live to Foxglove.
pub(crate) struct RecordTo<'a> {
    /// The output directory.
    pub dir: &'a Path,
    /// The run's metadata (see `session::run_metadata`).
    pub metadata: &'a BTreeMap<String, String>,
    /// `--foxglove`'s address, if given.
    pub foxglove: Option<&'a str>,
}

/// Runs the mission on `inner`, recorded as `to` says, showing progress on `bar` with
/// `message` as its text. When the loop fails or Ctrl-C stops it, what was recorded is kept
/// (the file is valid up to that step) and the loop's error is returned. Gives back the
/// report, the inner link and the recording's statistics.
pub(crate) fn run_recorded<L: Link>(
    planner: &mut OnlinePlanner<'_>,
    inner: L,
    scenario: &Scenario,
    to: RecordTo<'_>,
    bar: &ProgressBar,
    message: impl Fn(&Progress) -> String,
) -> Result<(RunReport, L, RecordStats)> {
    let RecordTo {
        dir: out,
        metadata,
        foxglove,
    } = to;
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    // Ctrl-C ends the loop at the next step; the recording keeps what happened until then.
    let inner = super::interrupt::interruptible(inner);
    let mut recording = RecordingLink::create(inner, &out.join("run.mcap"), scenario, metadata)?;
    if let Some(addr) = foxglove {
        let (view, url) = LiveView::start(addr, &scenario.name)?;
        notice(
            bar,
            &format!("live view: {url} (Foxglove: Open connection → Foxglove WebSocket)"),
        );
        recording.recorder().set_live(Box::new(view));
    }
    let result = planner.run(&mut recording, &mut |p| {
        bar.set_length(p.total as u64);
        bar.set_position(p.done as u64);
        bar.set_message(message(p));
    });
    bar.finish_and_clear();
    let report = match result {
        Ok(report) => report,
        Err(e) => {
            // Keep what was recorded: the file is valid up to the failure.
            let _ = recording.finish(None);
            return Err(anyhow!(e));
        }
    };
    let (inner, stats) = recording.finish(Some(&report))?;
    Ok((report, inner.into_inner(), stats))
}

/// The bar text of a bridge run: mission time and η*.
pub(crate) fn bridge_message(p: &Progress) -> String {
    format!("{:5.1} s, η* = {:.1} s", p.time, p.eta)
}

/// The bar text of a replay: mission time.
pub(crate) fn replay_message(p: &Progress) -> String {
    format!("{:5.1} s", p.time)
}

/// The run metadata (`run_metadata`'s map) as run-info JSON fields: `argv` and `search` as
/// JSON, the rest as strings.
fn info_fields(metadata: &BTreeMap<String, String>) -> Vec<(String, serde_json::Value)> {
    metadata
        .iter()
        .map(|(k, v)| {
            let value = if k == meta::ARGV || k == meta::SEARCH || k == meta::CONFIG {
                serde_json::from_str(v).unwrap_or_else(|_| v.clone().into())
            } else {
                v.clone().into()
            };
            (k.clone(), value)
        })
        .collect()
}

/// `inner`, also recording into the bag at `bag` when given (`umbrella run --bag`).
pub(crate) fn recording_link<L: Link>(
    inner: L,
    bag: Option<&Path>,
    scenario: &Scenario,
    metadata: &BTreeMap<String, String>,
) -> Result<BagRecordingLink<L>> {
    let recorder = bag
        .map(|path| {
            if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
                std::fs::create_dir_all(dir)
                    .with_context(|| format!("cannot create {}", dir.display()))?;
            }
            let opts = BagRecordOptions {
                metadata: info_fields(metadata),
                ..BagRecordOptions::default()
            };
            BagRecorder::create(path, scenario, opts)
                .with_context(|| format!("cannot create the bag {}", path.display()))
        })
        .transpose()?;
    Ok(BagRecordingLink::maybe(inner, recorder))
}

/// Closes the bag of [`recording_link`], if any.
pub(crate) fn finish_recording<L: Link>(link: BagRecordingLink<L>) -> Result<Option<BagStats>> {
    Ok(link.finish()?.1)
}
