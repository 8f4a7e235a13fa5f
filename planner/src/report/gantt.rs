//! The Gantt chart of a run (like the paper's Fig. 4): robots × time, subtasks as bars coloured
//! by task and labelled by proposition, replanning marks as vertical lines (colour by reason),
//! failed robots greyed out from their failure on.

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::{PALETTE, e};
use crate::online::{ReplanReason, RunReport};
use crate::scene::Scenario;

/// Canvas size for `scenario`'s robots.
pub(crate) fn size(scenario: &Scenario) -> (u32, u32) {
    (1200, 110 + 28 * scenario.robots.len() as u32)
}

pub(crate) fn draw<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    scenario: &Scenario,
    report: &RunReport,
) -> Result<(), String> {
    let robots: Vec<&str> = scenario.robots.iter().map(|r| r.name.as_str()).collect();
    let rows = robots.len().max(1) as f64;
    root.fill(&WHITE).map_err(e)?;
    // Room on the right for the legend.
    let t_max = report.end_time.max(1.0) * 1.2;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!(
                "{}: average makespan {:.1} s, {}/{} subtasks, {} replans",
                report.scene,
                report.average_makespan,
                report.subtasks_completed,
                report.subtasks_total,
                report.replans.len()
            ),
            ("sans-serif", 18),
        )
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(50)
        .build_cartesian_2d(0.0..t_max, -0.5..rows - 0.5)
        .map_err(e)?;
    chart
        .configure_mesh()
        .disable_y_mesh()
        .y_labels(robots.len())
        .y_label_formatter(&|y| {
            // Row r (from the bottom) is centred on y = r and holds robot n - 1 - r.
            let r = y.round();
            if (y - r).abs() < 1e-6 && r >= 0.0 && (r as usize) < robots.len() {
                robots[robots.len() - 1 - r as usize].to_string()
            } else {
                String::new()
            }
        })
        .x_desc("time [s]")
        .draw()
        .map_err(e)?;
    let row = |name: &str| {
        robots
            .iter()
            .position(|r| *r == name)
            .map(|i| (robots.len() - 1 - i) as f64)
    };
    // Replanning marks first, so bars and labels stay readable on top of them.
    for r in &report.replans {
        let colour = match r.reason {
            ReplanReason::Degradation => RGBColor(255, 140, 0),
            ReplanReason::NewTask => RGBColor(0, 150, 0),
            ReplanReason::RobotFailure => RGBColor(90, 90, 90),
            ReplanReason::Initial | ReplanReason::Periodic => RGBColor(0, 0, 200),
            ReplanReason::Observed => RGBColor(0, 150, 150),
            ReplanReason::Recovery => RGBColor(200, 0, 0),
        };
        let style = if r.adopted {
            colour.stroke_width(2)
        } else {
            colour.mix(0.5).stroke_width(1)
        };
        chart
            .draw_series(LineSeries::new(
                vec![(r.time, -0.5), (r.time, rows - 0.5)],
                style,
            ))
            .map_err(e)?;
    }
    for (name, t) in &report.failures {
        if let Some(y) = row(name) {
            chart
                .draw_series(std::iter::once(Rectangle::new(
                    [(*t, y - 0.4), (t_max, y + 0.4)],
                    RGBColor(200, 200, 200).filled(),
                )))
                .map_err(e)?;
        }
    }
    let tasks: Vec<&String> = report.completion_times.keys().collect();
    let task_colour =
        |task: &str| PALETTE[tasks.iter().position(|t| *t == task).unwrap_or(0) % PALETTE.len()];
    for ex in &report.executed {
        let colour = task_colour(&ex.task);
        for r in &ex.robots {
            if let Some(y) = row(r) {
                chart
                    .draw_series(std::iter::once(Rectangle::new(
                        [(ex.start, y - 0.35), (ex.end, y + 0.35)],
                        colour.filled(),
                    )))
                    .map_err(e)?;
                let px =
                    chart.backend_coord(&(ex.end, y)).0 - chart.backend_coord(&(ex.start, y)).0;
                let label = fit_label(&ex.proposition, px);
                if !label.is_empty() {
                    chart
                        .draw_series(std::iter::once(Text::new(
                            label,
                            (ex.start, y),
                            ("sans-serif", 9)
                                .into_font()
                                .color(&BLACK)
                                .pos(Pos::new(HPos::Left, VPos::Center)),
                        )))
                        .map_err(e)?;
                }
            }
        }
    }
    // Legend: one swatch per task (drawn as empty series so plotters lays them out).
    for task in &tasks {
        let c = task_colour(task);
        chart
            .draw_series(std::iter::empty::<Rectangle<(f64, f64)>>())
            .map_err(e)?
            .label(task.as_str())
            .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 12, y + 5)], c.filled()));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK.mix(0.3))
        .label_font(("sans-serif", 11))
        .draw()
        .map_err(e)?;
    root.present().map_err(e)?;
    Ok(())
}

/// The label that fits a bar `px` pixels wide at 9 px (about 5 px per character): the
/// proposition, else its short form (`monitor_a` → `mon_a`), else a cut with an ellipsis.
fn fit_label(proposition: &str, px: i32) -> String {
    let fits = ((px - 3).max(0) / 5) as usize;
    let short = match proposition.split_once('_') {
        Some((c, t)) => format!("{}_{t}", c.chars().take(3).collect::<String>()),
        None => proposition.to_string(),
    };
    if proposition.chars().count() <= fits {
        proposition.to_string()
    } else if short.chars().count() <= fits {
        short
    } else if fits >= 3 {
        short.chars().take(fits - 1).chain(['…']).collect()
    } else {
        String::new()
    }
}
