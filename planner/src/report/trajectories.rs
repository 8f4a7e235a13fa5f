//! The workspace plot of a run (like the top of the paper's Fig. 1): obstacles, static regions,
//! target trajectories (thick, from when they appear), robot trajectories (thin; UAVs dashed),
//! where each subtask started, and where robots failed.

use nalgebra::Point2;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::{PALETTE, e};
use crate::online::RunReport;
use crate::scene::{Mobility, Scenario};

const TARGET_COLOURS: [RGBColor; 6] = [
    RGBColor(228, 26, 28),
    RGBColor(152, 78, 163),
    RGBColor(255, 127, 0),
    RGBColor(166, 86, 40),
    RGBColor(247, 129, 191),
    RGBColor(77, 175, 74),
];

/// Width of the legend panel right of the plot, px.
const LEGEND_W: u32 = 240;

/// Canvas size: a 900 px wide plot with height following the workspace's aspect ratio, and
/// the legend panel beside it.
pub(crate) fn size(scenario: &Scenario) -> (u32, u32) {
    let w = &scenario.workspace;
    let (dx, dy) = ((w.max.x - w.min.x).max(1.0), (w.max.y - w.min.y).max(1.0));
    let plot_w = 780.0;
    let plot_h = (plot_w * dy / dx).clamp(200.0, 1600.0);
    (900 + LEGEND_W, plot_h as u32 + 90)
}

/// How a legend entry is drawn.
enum Swatch {
    Line(RGBColor, u32),
    Dashed(RGBColor),
    Area(RGBColor),
    Cross(RGBColor),
}

fn draw_legend<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    entries: &[(String, Swatch)],
) -> Result<(), String> {
    let font = ("sans-serif", 12).into_font().color(&BLACK);
    for (i, (label, swatch)) in entries.iter().enumerate() {
        let y = 50 + 22 * i as i32;
        match swatch {
            Swatch::Line(c, w) => area
                .draw(&PathElement::new(vec![(8, y), (34, y)], c.stroke_width(*w)))
                .map_err(e)?,
            Swatch::Dashed(c) => {
                for x in [8, 18, 28] {
                    area.draw(&PathElement::new(
                        vec![(x, y), (x + 6, y)],
                        c.stroke_width(1),
                    ))
                    .map_err(e)?;
                }
            }
            Swatch::Area(c) => area
                .draw(&Rectangle::new([(8, y - 6), (34, y + 6)], c.filled()))
                .map_err(e)?,
            Swatch::Cross(c) => area
                .draw(&Cross::new((21, y), 4, c.stroke_width(2)))
                .map_err(e)?,
        }
        area.draw(&Text::new(label.clone(), (42, y - 7), font.clone()))
            .map_err(e)?;
    }
    Ok(())
}

fn circle(c: Point2<f64>, r: f64) -> Vec<(f64, f64)> {
    (0..48)
        .map(|i| {
            let a = i as f64 / 48.0 * std::f64::consts::TAU;
            (c.x + r * a.cos(), c.y + r * a.sin())
        })
        .collect()
}

pub(crate) fn draw<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    scenario: &Scenario,
    report: &RunReport,
) -> Result<(), String> {
    root.fill(&WHITE).map_err(e)?;
    let (w, _) = root.dim_in_pixel();
    let (plot, side) = root.split_horizontally(w.saturating_sub(LEGEND_W));
    let mut legend: Vec<(String, Swatch)> = Vec::new();
    let ws = &scenario.workspace;
    let dt = scenario.params.dt.max(1e-9);
    let mut chart = ChartBuilder::on(&plot)
        .caption(
            format!(
                "{}: trajectories to t = {:.0} s",
                report.scene, report.end_time
            ),
            ("sans-serif", 18),
        )
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(58)
        .build_cartesian_2d(ws.min.x..ws.max.x, ws.min.y..ws.max.y)
        .map_err(e)?;
    chart
        .configure_mesh()
        .light_line_style(RGBColor(235, 235, 235))
        .x_desc("x [m]")
        .y_desc("y [m]")
        .draw()
        .map_err(e)?;

    for o in &scenario.obstacles {
        let water = o.kind.contains("reservoir") || o.kind.contains("lake");
        let fill = if water {
            RGBColor(166, 206, 227)
        } else {
            RGBColor(214, 196, 160)
        };
        let pts: Vec<(f64, f64)> = o.polygon.iter().map(|p| (p.x, p.y)).collect();
        chart
            .draw_series(std::iter::once(Polygon::new(pts.clone(), fill.filled())))
            .map_err(e)?;
        let n = pts.len().max(1) as f64;
        let c = (
            pts.iter().map(|p| p.0).sum::<f64>() / n,
            pts.iter().map(|p| p.1).sum::<f64>() / n,
        );
        chart
            .draw_series(std::iter::once(Text::new(
                o.name.clone(),
                c,
                ("sans-serif", 10)
                    .into_font()
                    .color(&RGBColor(90, 90, 90))
                    .pos(Pos::new(HPos::Center, VPos::Center)),
            )))
            .map_err(e)?;
    }

    for (m, t) in scenario.targets.iter().enumerate() {
        let colour = TARGET_COLOURS[m % TARGET_COLOURS.len()];
        if t.is_static() {
            let p = t.motion.start();
            chart
                .draw_series(std::iter::once(Polygon::new(
                    circle(p, scenario.params.proximity.max(5.0)),
                    colour.mix(0.35).filled(),
                )))
                .map_err(e)?;
            chart
                .draw_series(std::iter::once(Text::new(
                    format!("{} ({})", t.name, t.kind),
                    (p.x, p.y + scenario.params.proximity.max(5.0) + 4.0),
                    ("sans-serif", 11)
                        .into_font()
                        .color(&BLACK)
                        .pos(Pos::new(HPos::Center, VPos::Bottom)),
                )))
                .map_err(e)?;
            continue;
        }
        let Some(track) = report.target_tracks.get(m) else {
            continue;
        };
        let from = ((t.appears_at / dt).ceil().max(0.0) as usize).min(track.len());
        let pts: Vec<(f64, f64)> = track[from..].iter().map(|p| (p.x, p.y)).collect();
        if pts.is_empty() {
            continue;
        }
        chart
            .draw_series(LineSeries::new(pts.clone(), colour.stroke_width(4)))
            .map_err(e)?;
        legend.push((
            format!("target {} ({})", t.name, t.kind),
            Swatch::Line(colour, 4),
        ));
        chart
            .draw_series([
                Circle::new(pts[0], 5, colour.filled()).into_dyn(),
                TriangleMarker::new(pts[pts.len() - 1], 7, colour.filled()).into_dyn(),
            ])
            .map_err(e)?;
        chart
            .draw_series(std::iter::once(Text::new(
                t.name.clone(),
                (pts[pts.len() - 1].0 + 6.0, pts[pts.len() - 1].1 + 6.0),
                ("sans-serif", 14).into_font().color(&colour),
            )))
            .map_err(e)?;
    }

    let mut type_in_legend = vec![false; scenario.robot_types.len()];
    for (n, robot) in scenario.robots.iter().enumerate() {
        let Some(track) = report.robot_tracks.get(n) else {
            continue;
        };
        let ty = &scenario.robot_types[robot.robot_type];
        let colour = PALETTE[robot.robot_type % PALETTE.len()];
        let pts: Vec<(f64, f64)> = track.iter().map(|p| (p.x, p.y)).collect();
        if pts.is_empty() {
            continue;
        }
        let style = colour.mix(0.8).stroke_width(1);
        if ty.mobility == Mobility::Air {
            chart
                .draw_series(DashedLineSeries::new(pts.clone(), 6, 4, style))
                .map_err(e)?;
        } else {
            chart
                .draw_series(LineSeries::new(pts.clone(), style))
                .map_err(e)?;
        }
        if !type_in_legend[robot.robot_type] {
            type_in_legend[robot.robot_type] = true;
            let label = format!(
                "robots {} ({}, {:.0} m/s)",
                ty.name,
                if ty.mobility == Mobility::Air {
                    "UAV"
                } else {
                    "ground"
                },
                ty.max_speed
            );
            let swatch = if ty.mobility == Mobility::Air {
                Swatch::Dashed(colour)
            } else {
                Swatch::Line(colour, 2)
            };
            legend.push((label, swatch));
        }
        chart
            .draw_series(std::iter::once(Rectangle::new(
                [
                    (pts[0].0 - 4.0, pts[0].1 - 4.0),
                    (pts[0].0 + 4.0, pts[0].1 + 4.0),
                ],
                colour.filled(),
            )))
            .map_err(e)?;
    }

    // Where each subtask started: the target's position at the start time.
    for ex in &report.executed {
        let Some(m) = scenario
            .resolve_proposition(&ex.proposition)
            .map(|(_, m)| m)
        else {
            continue;
        };
        let k = (ex.start / dt).round().max(0.0) as usize;
        let p = match report
            .target_tracks
            .get(m)
            .and_then(|t| t.get(k).or(t.last()))
        {
            Some(p) => *p,
            None => scenario.targets[m].motion.start(),
        };
        chart
            .draw_series(std::iter::once(Cross::new(
                (p.x, p.y),
                4,
                BLACK.stroke_width(2),
            )))
            .map_err(e)?;
        chart
            .draw_series(std::iter::once(Text::new(
                ex.proposition.clone(),
                (p.x + 5.0, p.y - 5.0),
                ("sans-serif", 9).into_font().color(&RGBColor(40, 40, 40)),
            )))
            .map_err(e)?;
    }

    for (name, t) in &report.failures {
        let Some(n) = scenario.robot_index(name) else {
            continue;
        };
        let k = (t / dt).round().max(0.0) as usize;
        if let Some(p) = report
            .robot_tracks
            .get(n)
            .and_then(|tr| tr.get(k).or(tr.last()))
        {
            chart
                .draw_series(std::iter::once(Cross::new(
                    (p.x, p.y),
                    8,
                    RED.stroke_width(3),
                )))
                .map_err(e)?;
            chart
                .draw_series(std::iter::once(Text::new(
                    format!("{name} failed at {t:.0} s"),
                    (p.x + 8.0, p.y + 8.0),
                    ("sans-serif", 11).into_font().color(&RED),
                )))
                .map_err(e)?;
        }
    }

    if scenario
        .obstacles
        .iter()
        .any(|o| o.kind.contains("reservoir") || o.kind.contains("lake"))
    {
        legend.push((
            "water (ground robots go round)".into(),
            Swatch::Area(RGBColor(166, 206, 227)),
        ));
    }
    if scenario
        .obstacles
        .iter()
        .any(|o| !(o.kind.contains("reservoir") || o.kind.contains("lake")))
    {
        legend.push((
            "obstacle (ground robots go round)".into(),
            Swatch::Area(RGBColor(214, 196, 160)),
        ));
    }
    legend.push((
        "subtask start (target position)".into(),
        Swatch::Cross(BLACK),
    ));
    if !report.failures.is_empty() {
        legend.push(("robot failure".into(), Swatch::Cross(RED)));
    }
    side.draw(&Text::new(
        "targets: ● start, ▲ end;  robots: ■ start".to_string(),
        (8, 20),
        ("sans-serif", 11).into_font().color(&RGBColor(60, 60, 60)),
    ))
    .map_err(e)?;
    draw_legend(&side, &legend)?;
    root.present().map_err(e)?;
    Ok(())
}
