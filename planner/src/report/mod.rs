//! Figures. Of a run: the Gantt chart (`gantt.svg`/`.png`, like the paper's Fig. 4) and
//! the workspace plot (`trajectories.svg`/`.png`, like the top of Fig. 1), drawn with plotters
//! from a [`RunReport`] (live, or read back from a recording with
//! [`Recording::run_report`](crate::record::Recording::run_report)). Of the experiments:
//! `bench quality`'s reductions, the convergence curves and the prediction plot.
//!
//! SVGs need no fonts (text stays text). PNGs are rendered with plotters' bitmap backend and
//! text rasterised from an embedded DejaVu Sans (`src/report/font/`, Bitstream Vera licence,
//! free to redistribute), so the default build needs no system font libraries.

mod bitmap;
mod figures;
mod gantt;
mod trajectories;

pub use figures::{convergence_svg, predictions_svg, quality_svg};

use std::path::{Path, PathBuf};

use plotters::prelude::*;

use crate::online::RunReport;
use crate::scene::Scenario;

pub(crate) const PALETTE: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(23, 190, 207),
];

pub(crate) fn e(err: impl std::fmt::Display) -> String {
    err.to_string()
}

/// A report could not be drawn or written.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// A file could not be created or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The figure's data could not be computed (a prediction or a calibration failed).
    #[error(transparent)]
    Predict(#[from] crate::predict::PredictError),
    /// Plotting failed.
    #[error("{path}: cannot draw: {why}")]
    Draw {
        /// The file.
        path: String,
        /// What went wrong.
        why: String,
    },
}

/// The files [`write_plots`] wrote.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct PlotFiles {
    /// Gantt chart, SVG.
    pub gantt_svg: PathBuf,
    /// Gantt chart, PNG.
    pub gantt_png: PathBuf,
    /// Workspace and trajectories, SVG.
    pub trajectories_svg: PathBuf,
    /// Workspace and trajectories, PNG.
    pub trajectories_png: PathBuf,
}

fn svg(
    path: &Path,
    size: (u32, u32),
    draw: impl FnOnce(DrawingArea<SVGBackend<'_>, plotters::coord::Shift>) -> Result<(), String>,
) -> Result<(), ReportError> {
    let mut text = String::new();
    {
        let root = SVGBackend::with_string(&mut text, size).into_drawing_area();
        draw(root).map_err(|why| ReportError::Draw {
            path: path.display().to_string(),
            why,
        })?;
    }
    std::fs::write(path, text).map_err(|source| ReportError::Io {
        path: path.display().to_string(),
        source,
    })
}

/// Draws the Gantt chart of `report` as SVG.
pub fn gantt_svg(scenario: &Scenario, report: &RunReport, path: &Path) -> Result<(), ReportError> {
    svg(path, gantt::size(scenario), |root| {
        gantt::draw(root, scenario, report)
    })
}

/// Draws the Gantt chart of `report` as PNG.
pub fn gantt_png(scenario: &Scenario, report: &RunReport, path: &Path) -> Result<(), ReportError> {
    bitmap::render(path, gantt::size(scenario), |root| {
        gantt::draw(root, scenario, report)
    })
}

/// Draws the workspace, obstacles and trajectories of `report` as SVG.
pub fn trajectories_svg(
    scenario: &Scenario,
    report: &RunReport,
    path: &Path,
) -> Result<(), ReportError> {
    svg(path, trajectories::size(scenario), |root| {
        trajectories::draw(root, scenario, report)
    })
}

/// Draws the workspace, obstacles and trajectories of `report` as PNG.
pub fn trajectories_png(
    scenario: &Scenario,
    report: &RunReport,
    path: &Path,
) -> Result<(), ReportError> {
    bitmap::render(path, trajectories::size(scenario), |root| {
        trajectories::draw(root, scenario, report)
    })
}

/// Writes `gantt.svg`, `gantt.png`, `trajectories.svg` and `trajectories.png` into `dir`.
pub fn write_plots(
    scenario: &Scenario,
    report: &RunReport,
    dir: &Path,
) -> Result<PlotFiles, ReportError> {
    let files = PlotFiles {
        gantt_svg: dir.join("gantt.svg"),
        gantt_png: dir.join("gantt.png"),
        trajectories_svg: dir.join("trajectories.svg"),
        trajectories_png: dir.join("trajectories.png"),
    };
    gantt_svg(scenario, report, &files.gantt_svg)?;
    gantt_png(scenario, report, &files.gantt_png)?;
    trajectories_svg(scenario, report, &files.trajectories_svg)?;
    trajectories_png(scenario, report, &files.trajectories_png)?;
    Ok(files)
}
