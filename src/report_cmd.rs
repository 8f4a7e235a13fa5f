//! `umbrella report DIR`: regenerates the plots and the summary from `DIR/run.mcap`; and the
//! output writer `run` and `replay` share (plots + `summary.json` with the recording's counts).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use planner::online::RunReport;
use planner::record::RecordStats;
use planner::scene::Scenario;

/// Arguments of `umbrella report`.
#[derive(clap::Args)]
pub struct ReportArgs {
    /// Run directory holding `run.mcap` (or the .mcap file itself); outputs go beside it.
    dir: PathBuf,
    /// Print the summary as JSON.
    #[arg(long)]
    json: bool,
}

/// Writes `gantt.svg/png`, `trajectories.svg/png` and `summary.json` into `dir`; returns the
/// summary and the Gantt chart's path.
pub fn write_outputs(
    scenario: &Scenario,
    report: &RunReport,
    dir: &Path,
    recording: &RecordStats,
) -> Result<(serde_json::Value, PathBuf)> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let files = planner::report::write_plots(scenario, report, dir)?;
    let mut summary = crate::summary_json(report, &files.gantt_svg);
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

/// Runs `umbrella report`.
pub fn run(args: ReportArgs) -> Result<()> {
    let (dir, file) = if args.dir.extension().is_some_and(|e| e == "mcap") {
        let dir = args
            .dir
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .map_or_else(|| PathBuf::from("."), Path::to_path_buf);
        (dir, args.dir.clone())
    } else {
        (args.dir.clone(), args.dir.join("run.mcap"))
    };
    let recording = planner::record::read(&file)?;
    let scenario = recording.scenario()?;
    let report = recording.run_report()?;
    let stats = RecordStats {
        path: file.display().to_string(),
        total: recording.counts.values().sum(),
        messages: recording.counts.clone(),
    };
    let (summary, gantt) = write_outputs(&scenario, &report, &dir, &stats)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else {
        println!(
            "{}: {} messages on {} channels; wrote {}, {}, {} and {}",
            file.display(),
            stats.total,
            stats.messages.len(),
            gantt.display(),
            dir.join("gantt.png").display(),
            dir.join("trajectories.svg").display(),
            dir.join("summary.json").display(),
        );
    }
    Ok(())
}

/// This process's peak resident memory so far, KiB (`VmHWM` of /proc/self/status; `None`
/// where there is no procfs).
pub fn peak_rss_kib() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
}
