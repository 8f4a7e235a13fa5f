//! What `umbrella bridge lcm` and `umbrella bridge ros1` do once their link is up: the
//! recorded loop, the link's end of run, the outputs and summary, and the outcome printed.
//! What only one bus does (ROS's node statistics and its shutdown) comes in through
//! [`BridgeHooks`].

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::Result;
use indicatif::ProgressBar;
use planner::bridge_common::BridgeLink;
use planner::online::OnlinePlanner;
use planner::scene::Scenario;

use super::outputs::{peak_rss_kib, print_outcome, print_task, write_outputs, write_summary};
use super::recorded_loop::{RecordTo, bridge_message, run_recorded};

/// A bridge run: where it is recorded and how its outcome is shown.
pub(crate) struct BridgeRun<'a> {
    /// The scene.
    pub scenario: &'a Scenario,
    /// The output directory (run.mcap, plots, summary.json).
    pub out: &'a Path,
    /// The run's metadata (see `session::run_metadata`).
    pub metadata: &'a BTreeMap<String, String>,
    /// `--foxglove`'s address, if given.
    pub foxglove: Option<&'a str>,
    /// `--json`: the summary on stdout instead of the text report.
    pub json: bool,
    /// The loop's progress bar.
    pub bar: &'a ProgressBar,
    /// What the recording line says after the message count, e.g. `open in Foxglove`.
    pub recording_hint: &'a str,
}

/// What one bus adds to [`run_bridge`]; every hook does nothing by default.
pub(crate) trait BridgeHooks<L> {
    /// The run failed (the loop, the link's end of run, or the outputs) and its error is
    /// about to be returned.
    fn failed(&mut self) {}
    /// Adds the bus's own keys to the summary before it is written.
    fn extend_summary(&mut self, _link: &L, _summary: &mut serde_json::Value) -> Result<()> {
        Ok(())
    }
    /// The summary is written; the outcome is printed next.
    fn written(&mut self, _link: &L) {}
}

/// No hooks (LCM).
impl<L> BridgeHooks<L> for () {}

/// Runs `planner` on `link` recorded as `run` says, ends the link's run, writes the outputs
/// and `summary.json` (with the link's `tasks`, its `link` statistics and `peak_rss_kib`) and
/// prints the outcome. `hooks` are told of a failure at every step.
pub(crate) fn run_bridge<L: BridgeLink>(
    planner: &mut OnlinePlanner<'_>,
    link: L,
    run: BridgeRun<'_>,
    hooks: &mut impl BridgeHooks<L>,
) -> Result<()> {
    let result = run_and_write(planner, link, &run, hooks);
    if result.is_err() {
        hooks.failed();
    }
    result
}

fn run_and_write<L: BridgeLink>(
    planner: &mut OnlinePlanner<'_>,
    link: L,
    run: &BridgeRun<'_>,
    hooks: &mut impl BridgeHooks<L>,
) -> Result<()> {
    let (report, mut link, stats) = run_recorded(
        planner,
        link,
        run.scenario,
        RecordTo {
            dir: run.out,
            metadata: run.metadata,
            foxglove: run.foxglove,
        },
        run.bar,
        bridge_message,
    )?;
    link.finish(&report)?;

    let (mut summary, gantt_path) = write_outputs(run.scenario, &report, run.out, &stats)?;
    summary["tasks"] = serde_json::to_value(link.tasks())?;
    summary["link"] = serde_json::to_value(link.stats())?;
    // A long-running process reports how much memory it needed at most.
    summary["peak_rss_kib"] = serde_json::json!(peak_rss_kib());
    hooks.extend_summary(&link, &mut summary)?;
    write_summary(run.out, &summary)?;
    hooks.written(&link);
    print_outcome(run.json, &summary, &report, &gantt_path, || {
        println!(
            "Recording: {} ({} messages; {})",
            stats.path, stats.total, run.recording_hint
        );
        for t in link.tasks() {
            print_task(t.id, &t.name, &t.state, &t.message);
        }
    })?;
    Ok(())
}
