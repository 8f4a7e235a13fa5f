//! Glue shared by the commands that drive the online loop (`umbrella run`, `umbrella bridge …`,
//! `umbrella replay` of logs and bags): the progress bar, the recorded run and the summary file.

use std::collections::BTreeMap;
use std::fmt::{Debug, Display};
use std::path::Path;

use anyhow::{Context, Result, anyhow};
use indicatif::{ProgressBar, ProgressStyle};
use planner::online::{Link, OnlinePlanner, Progress, RunReport};
use planner::record::{RecordStats, RecordingLink};
use planner::scene::Scenario;

/// The progress bar of a run (simulated or live).
pub const RUN_BAR: &str = "{spinner} t = {msg} [{bar:30}] {pos}/{len} subtasks done";
/// The progress bar of a replay.
pub const REPLAY_BAR: &str = "{spinner} replay t = {msg} [{bar:30}] {pos}/{len} subtasks";

/// A progress bar for the online loop in the style `template` (see [`RUN_BAR`],
/// [`REPLAY_BAR`]); hidden with `--json`.
pub fn loop_progress_bar(json: bool, template: &str) -> Result<ProgressBar> {
    let bar = if json {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(0)
    };
    bar.set_style(ProgressStyle::with_template(template).map_err(|e| anyhow!("{e}"))?);
    Ok(bar)
}

/// Prints a notice above `bar` on a terminal, else (and with `--json`) to stderr.
pub fn notice(bar: &ProgressBar, message: &str) {
    if bar.is_hidden() {
        eprintln!("{message}");
    } else {
        bar.println(message);
    }
}

/// Runs the mission on `inner`, recorded to `out/run.mcap` (`out` is created), showing progress
/// on `bar` with `message` as its text. When the loop fails or Ctrl-C stops it, what was
/// recorded is kept (the file is valid up to that step) and the loop's error is returned. Gives back the report, the
/// inner link and the recording's statistics.
pub fn run_recorded<L: Link>(
    planner: &mut OnlinePlanner<'_>,
    inner: L,
    out: &Path,
    scenario: &Scenario,
    metadata: &BTreeMap<String, String>,
    bar: &ProgressBar,
    message: impl Fn(&Progress) -> String,
) -> Result<(RunReport, L, RecordStats)> {
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    // Ctrl-C ends the loop at the next step; the recording keeps what happened until then.
    let inner = crate::interrupt::Interruptible::new(inner);
    let mut recording = RecordingLink::create(inner, &out.join("run.mcap"), scenario, metadata)?;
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
    Ok((report, inner.0, stats))
}

/// Writes `summary` to `out/summary.json`.
pub fn write_summary(out: &Path, summary: &serde_json::Value) -> Result<()> {
    std::fs::write(
        out.join("summary.json"),
        serde_json::to_string_pretty(summary)?,
    )?;
    Ok(())
}

/// Prints `summary` as JSON with `--json`, else the run report (with the Gantt chart's path
/// `gantt`) followed by what `human` prints.
pub fn print_outcome(
    json: bool,
    summary: &serde_json::Value,
    report: &RunReport,
    gantt: &Path,
    human: impl FnOnce(),
) -> Result<()> {
    if json {
        println!("{}", serde_json::to_string_pretty(summary)?);
    } else {
        crate::print_report(report, gantt);
        human();
    }
    Ok(())
}

/// Prints one line of a bridge's task table: id, name, state and the detail, if any.
pub fn print_task(id: impl Display, name: &str, state: &dyn Debug, message: &str) {
    println!(
        "  task id {:3} {:10} {:?}{}",
        id,
        name,
        state,
        if message.is_empty() {
            String::new()
        } else {
            format!(": {message}")
        }
    );
}

/// The bar text of a bridge run: mission time and η*.
pub fn bridge_message(p: &Progress) -> String {
    format!("{:5.1} s, η* = {:.1} s", p.time, p.eta)
}

/// The bar text of a replay: mission time.
pub fn replay_message(p: &Progress) -> String {
    format!("{:5.1} s", p.time)
}

/// A replay check's per-robot comparison, `NAME recorded/replayed` with ` DIFFERS` where the
/// steps differ, joined by commas.
pub fn per_robot_steps(robots: &[(String, usize, usize, bool)]) -> String {
    robots
        .iter()
        .map(|(r, a, b, same)| format!("{r} {a}/{b}{}", if *same { "" } else { " DIFFERS" }))
        .collect::<Vec<_>>()
        .join(", ")
}
