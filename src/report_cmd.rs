//! `umbrella report DIR`: regenerates the plots and the summary from `DIR/run.mcap`.

use std::path::{Path, PathBuf};

use anyhow::Result;
use planner::record::RecordStats;

use crate::session::outputs::write_outputs;

/// Arguments of `umbrella report`.
#[derive(clap::Args)]
pub(crate) struct ReportArgs {
    /// Run directory holding `run.mcap` (or the .mcap file itself); outputs go beside it.
    dir: PathBuf,
    /// Print the summary as JSON.
    #[arg(long)]
    json: bool,
}

/// Runs `umbrella report`.
pub(crate) fn run(args: ReportArgs) -> Result<()> {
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
