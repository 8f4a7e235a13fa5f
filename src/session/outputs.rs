//! What a run leaves behind: plots, `summary.json`, and the report printed at the end.

use std::fmt::{Debug, Display};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use planner::online::RunReport;
use planner::record::RecordStats;
use planner::scene::Scenario;

/// Writes `gantt.svg/png`, `trajectories.svg/png` and `summary.json` into `dir`; returns the
/// summary and the Gantt chart's path.
pub(crate) fn write_outputs(
    scenario: &Scenario,
    report: &RunReport,
    dir: &Path,
    recording: &RecordStats,
) -> Result<(serde_json::Value, PathBuf)> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let files = planner::report::write_plots(scenario, report, dir)?;
    let mut summary = summary_json(report, &files.gantt_svg);
    let recording_file = Path::new(&recording.path)
        .file_name()
        .map(|f| dir.join(f))
        .unwrap_or_else(|| dir.join("run.mcap"));
    if let Some(o) = summary.as_object_mut() {
        o.insert("dt".into(), scenario.params.dt.into());
        o.insert(
            "gantt_png".into(),
            files.gantt_png.display().to_string().into(),
        );
        o.insert(
            "trajectories".into(),
            files.trajectories_svg.display().to_string().into(),
        );
        o.insert(
            "trajectories_png".into(),
            files.trajectories_png.display().to_string().into(),
        );
        o.insert(
            "recording".into(),
            serde_json::json!({
                "file": recording_file.display().to_string(),
                "messages": recording.messages,
                "total": recording.total,
            }),
        );
    }
    let path = dir.join("summary.json");
    std::fs::write(&path, serde_json::to_string_pretty(&summary)?)
        .with_context(|| format!("cannot write {}", path.display()))?;
    Ok((summary, files.gantt_svg))
}

/// The summary JSON of a run report (`gantt`: the Gantt chart's path).
pub(crate) fn summary_json(report: &RunReport, gantt: &Path) -> serde_json::Value {
    serde_json::json!({
        "scene": report.scene,
        "average_makespan": report.average_makespan,
        "task_average_makespan": report.task_average_makespan,
        "subtasks_completed": report.subtasks_completed,
        "subtasks_total": report.subtasks_total,
        "trace_accepted": report.trace_accepted,
        "end_time": report.end_time,
        "replans": report.replans,
        "completion_times": report.completion_times,
        "executed": report.executed,
        "failures": report.failures,
        "held": report.held,
        "coverage": report.coverage,
        "joint_coverage": report.joint_coverage,
        "adaptive_delta": report.adaptive_delta,
        "gantt": gantt.display().to_string(),
    })
}

/// Prints the run report: completion, replans, task times, failures and the Gantt chart.
pub(crate) fn print_report(report: &RunReport, gantt: &Path) {
    println!(
        "{}: {}/{} subtasks done by t = {:.0} s, average makespan {:.1} s over subtasks \
         ({:.1} s over tasks), trace {}",
        report.scene,
        report.subtasks_completed,
        report.subtasks_total,
        report.end_time,
        report.average_makespan,
        report.task_average_makespan,
        if report.trace_accepted {
            "accepted"
        } else {
            "REJECTED"
        }
    );
    for r in &report.replans {
        let current = if r.eta_current.is_finite() {
            format!("current {:.1} s", r.eta_current)
        } else {
            "no current plan".to_string()
        };
        println!(
            "  replan at {:5.0} s ({:?}): {} nodes, η new {:.1} s vs {current} → {}",
            r.time,
            r.reason,
            r.nodes,
            r.eta_new,
            if r.adopted {
                "adopted"
            } else {
                "kept current plan"
            }
        );
    }
    let width = report
        .completion_times
        .keys()
        .map(String::len)
        .max()
        .unwrap_or(0);
    for (task, t) in &report.completion_times {
        println!("  task {task:width$} done at {t:6.1} s");
    }
    for (name, t) in &report.failures {
        println!("  robot {name} failed at {t:.0} s");
    }
    for h in &report.held {
        println!(
            "  robots held {:.1} s from {:.0} s: planning failed ({})",
            h.seconds, h.from, h.reason
        );
    }
    println!("Gantt chart: {}", gantt.display());
}

/// Writes `summary` to `out/summary.json`.
pub(crate) fn write_summary(out: &Path, summary: &serde_json::Value) -> Result<()> {
    std::fs::write(
        out.join("summary.json"),
        serde_json::to_string_pretty(summary)?,
    )?;
    Ok(())
}

/// Prints `summary` as JSON with `--json`, else the run report (with the Gantt chart's path
/// `gantt`) followed by what `human` prints.
pub(crate) fn print_outcome(
    json: bool,
    summary: &serde_json::Value,
    report: &RunReport,
    gantt: &Path,
    human: impl FnOnce(),
) -> Result<()> {
    if json {
        println!("{}", serde_json::to_string_pretty(summary)?);
    } else {
        print_report(report, gantt);
        human();
    }
    Ok(())
}

/// Prints one line of a bridge's task table: id, name, state and the detail, if any.
pub(crate) fn print_task(id: impl Display, name: &str, state: &dyn Debug, message: &str) {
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

/// A replay check's per-robot comparison, `NAME recorded/replayed` with ` DIFFERS` where the
/// steps differ, joined by commas.
pub(crate) fn per_robot_steps(robots: &[(String, usize, usize, bool)]) -> String {
    robots
        .iter()
        .map(|(r, a, b, same)| format!("{r} {a}/{b}{}", if *same { "" } else { " DIFFERS" }))
        .collect::<Vec<_>>()
        .join(", ")
}

/// This process's peak resident memory so far, KiB (`VmHWM` of /proc/self/status; `None`
/// where there is no procfs).
pub(crate) fn peak_rss_kib() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
}
