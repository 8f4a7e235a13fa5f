//! The Gantt chart of a run (like the paper's Fig. 4): robots × time, subtasks as bars,
//! replanning marks as vertical lines, failures in grey.

use std::path::Path;

use anyhow::{Result, anyhow};
use planner::online::{ReplanReason, RunReport};
use planner::scene::Scenario;
use plotters::prelude::*;

const PALETTE: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(23, 190, 207),
];

/// Draws `report` as an SVG Gantt chart at `path`.
pub fn draw(scenario: &Scenario, report: &RunReport, path: &Path) -> Result<()> {
    let robots: Vec<&str> = scenario.robots.iter().map(|r| r.name.as_str()).collect();
    let height = 80 + 28 * robots.len() as u32;
    let root = SVGBackend::new(path, (1000, height)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| anyhow!("{e}"))?;
    let t_max = report.end_time.max(1.0) * 1.02;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!(
                "{}: average makespan {:.1} s",
                report.scene, report.average_makespan
            ),
            ("sans-serif", 18),
        )
        .margin(10)
        .x_label_area_size(30)
        .y_label_area_size(50)
        .build_cartesian_2d(0.0..t_max, 0.0..robots.len() as f64)
        .map_err(|e| anyhow!("{e}"))?;
    chart
        .configure_mesh()
        .disable_y_mesh()
        .y_labels(robots.len())
        .y_label_formatter(&|y| {
            let i = (robots.len() as f64 - y - 0.5).round();
            if i >= 0.0 && (i as usize) < robots.len() && (y.fract() - 0.5).abs() < 1e-6 {
                robots[i as usize].to_string()
            } else {
                String::new()
            }
        })
        .x_desc("time [s]")
        .draw()
        .map_err(|e| anyhow!("{e}"))?;
    let row = |name: &str| {
        robots
            .iter()
            .position(|r| *r == name)
            .map(|i| (robots.len() - 1 - i) as f64)
    };
    let tasks: Vec<&String> = report.completion_times.keys().collect();
    for e in &report.executed {
        let colour = PALETTE[tasks.iter().position(|t| **t == e.task).unwrap_or(0) % PALETTE.len()];
        for r in &e.robots {
            if let Some(y) = row(r) {
                chart
                    .draw_series(std::iter::once(Rectangle::new(
                        [(e.start, y + 0.15), (e.end, y + 0.85)],
                        colour.filled(),
                    )))
                    .map_err(|e| anyhow!("{e}"))?;
                chart
                    .draw_series(std::iter::once(Text::new(
                        e.proposition.clone(),
                        (e.start, y + 0.6),
                        ("sans-serif", 10).into_font().color(&BLACK),
                    )))
                    .map_err(|e| anyhow!("{e}"))?;
            }
        }
    }
    for (name, t) in &report.failures {
        if let Some(y) = row(name) {
            chart
                .draw_series(std::iter::once(Rectangle::new(
                    [(*t, y + 0.1), (t_max, y + 0.9)],
                    RGBColor(190, 190, 190).filled(),
                )))
                .map_err(|e| anyhow!("{e}"))?;
        }
    }
    for r in &report.replans {
        let colour = match r.reason {
            ReplanReason::Degradation => RGBColor(255, 140, 0),
            ReplanReason::NewTask => RGBColor(0, 150, 0),
            ReplanReason::RobotFailure => RGBColor(120, 120, 120),
            ReplanReason::Initial | ReplanReason::Periodic => RGBColor(0, 0, 200),
        };
        chart
            .draw_series(LineSeries::new(
                vec![(r.time, 0.0), (r.time, robots.len() as f64)],
                colour.stroke_width(2),
            ))
            .map_err(|e| anyhow!("{e}"))?;
    }
    root.present().map_err(|e| anyhow!("{e}"))?;
    Ok(())
}
