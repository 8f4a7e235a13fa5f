//! The Gantt chart of a run (SVG): a thin caller of `planner::report`, which draws it (and the
//! PNG and trajectory plots that `run` writes through `report_cmd::write_outputs`).

use std::path::Path;

use anyhow::Result;
use planner::online::RunReport;
use planner::scene::Scenario;

/// Draws `report` as an SVG Gantt chart at `path`.
pub fn draw(scenario: &Scenario, report: &RunReport, path: &Path) -> Result<()> {
    planner::report::gantt_svg(scenario, report, path)?;
    Ok(())
}
