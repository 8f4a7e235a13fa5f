//! The experiments' figures: `bench quality`'s reductions against NTP, the convergence curves
//! of Fig. 3, and `predict eval --plot`'s forecasts with their CP regions. (The run's Gantt
//! chart and trajectory plot are in [`super::gantt_svg`] and [`super::trajectories_svg`].)

use std::path::Path;

use plotters::prelude::*;

use super::ReportError;
use crate::experiments::ConvergenceCurve;
use crate::predict::dataset::{DATASET_SIZE, DEFAULT_DATA_SEED};
use crate::predict::eval::score_table;
use crate::predict::{DataSet, Layout, Predictor, RegionRule, Split};
use crate::quality::CellReport;
use crate::scene::Scenario;

/// A drawing failure on `path`, as a [`ReportError`].
fn failed<E: std::fmt::Display>(path: &Path) -> impl Fn(E) -> ReportError + '_ {
    move |e| ReportError::Draw {
        path: path.display().to_string(),
        why: e.to_string(),
    }
}

/// One plotted point: (uncertainty level, reduction %, lower and upper end of its interval).
type Point = (f64, f64, f64, f64);

/// `bench quality`'s figure: the reduction of the mean and of the variance against NTP (with the mean's 95 % interval as
/// error bars), against the uncertainty level, one line per speed fraction.
pub fn quality_svg(reports: &[CellReport], path: &Path) -> Result<(), ReportError> {
    let root = SVGBackend::new(path, (1000, 450)).into_drawing_area();
    root.fill(&WHITE).map_err(failed(path))?;
    let panels = root.split_evenly((1, 2));
    let baseline = "NTP";
    let mut speeds: Vec<f64> = reports.iter().map(|r| r.cell.speed_fraction).collect();
    speeds.sort_by(f64::total_cmp);
    speeds.dedup();
    let max_level = reports
        .iter()
        .map(|r| r.cell.level)
        .max()
        .unwrap_or(1)
        .max(1);
    for (panel, variance) in panels.iter().zip([false, true]) {
        // (level, reduction %, lo %, hi %) per speed fraction.
        let series: Vec<(f64, Vec<Point>)> = speeds
            .iter()
            .map(|&v| {
                let pts = reports
                    .iter()
                    .filter(|r| r.cell.speed_fraction == v)
                    .filter_map(|r| {
                        let d = r.differences.iter().find(|d| d.baseline == baseline)?;
                        let base = r.methods.iter().find(|m| m.name == baseline)?;
                        let x = r.cell.level as f64;
                        Some(if variance {
                            let pct = |dv: f64| -100.0 * dv / base.variance.max(1e-12);
                            (
                                x,
                                d.variance_reduction_pct,
                                pct(d.variance.hi),
                                pct(d.variance.lo),
                            )
                        } else {
                            let pct = |dm: f64| -100.0 * dm / base.mean.max(1e-12);
                            (x, d.mean_reduction_pct, pct(d.mean.hi), pct(d.mean.lo))
                        })
                    })
                    .collect();
                (v, pts)
            })
            .collect();
        let (lo, hi) = series
            .iter()
            .flat_map(|(_, p)| p.iter().flat_map(|q| [q.2, q.3]))
            .filter(|x| x.is_finite())
            .fold((0.0f64, 0.0f64), |(a, b), x| (a.min(x), b.max(x)));
        let pad = ((hi - lo) * 0.1).max(1.0);
        let mut chart = ChartBuilder::on(panel)
            .caption(
                if variance {
                    format!("variance reduction vs {baseline} [%]")
                } else {
                    format!("mean reduction vs {baseline} [%] (95 % CI)")
                },
                ("sans-serif", 16),
            )
            .margin(12)
            .x_label_area_size(35)
            .y_label_area_size(50)
            .build_cartesian_2d(0.5..max_level as f64 + 0.5, (lo - pad)..(hi + pad))
            .map_err(failed(path))?;
        chart
            .configure_mesh()
            .x_desc("uncertainty level (waypoint noise, speed spread)")
            .x_labels(max_level)
            .draw()
            .map_err(failed(path))?;
        chart
            .draw_series(LineSeries::new(
                [(0.5, 0.0), (max_level as f64 + 0.5, 0.0)],
                BLACK.mix(0.4),
            ))
            .map_err(failed(path))?;
        for (i, (v, pts)) in series.iter().enumerate() {
            let colour = Palette99::pick(i).to_rgba();
            chart
                .draw_series(LineSeries::new(
                    pts.iter().map(|p| (p.0, p.1)),
                    colour.stroke_width(2),
                ))
                .map_err(failed(path))?
                .label(format!("target speed ×{v}"))
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], colour.stroke_width(2))
                });
            if !variance {
                chart
                    .draw_series(
                        pts.iter()
                            .filter(|p| p.2.is_finite() && p.3.is_finite())
                            .map(|p| {
                                ErrorBar::new_vertical(p.0, p.2, p.1, p.3, colour.filled(), 8)
                            }),
                    )
                    .map_err(failed(path))?;
            }
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(failed(path))?;
    }
    root.present().map_err(failed(path))?;
    Ok(())
}

/// Fig. 3: η* over search time at t = 0, one step curve per (ε, ζ) setting.
pub fn convergence_svg(
    curves: &[ConvergenceCurve],
    budget: f64,
    path: &Path,
) -> Result<(), ReportError> {
    let root = SVGBackend::new(path, (900, 500)).into_drawing_area();
    root.fill(&WHITE).map_err(failed(path))?;
    let (lo, hi) = curves
        .iter()
        .flat_map(|c| c.points.iter().map(|p| p.1))
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), e| {
            (a.min(e), b.max(e))
        });
    let (lo, hi) = if lo.is_finite() {
        (lo * 0.95, hi * 1.05)
    } else {
        (0.0, 1.0)
    };
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "CP-MCTS convergence at t = 0 (η* over search time)",
            ("sans-serif", 18),
        )
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(50)
        .build_cartesian_2d(0.0..budget.max(1e-3), lo..hi)
        .map_err(failed(path))?;
    chart
        .configure_mesh()
        .x_desc("search time [s]")
        .y_desc("η* [s]")
        .draw()
        .map_err(failed(path))?;
    for (i, c) in curves.iter().enumerate() {
        let colour = Palette99::pick(i).to_rgba();
        let mut pts: Vec<(f64, f64)> = Vec::new();
        for w in c.points.windows(2) {
            pts.push(w[0]);
            pts.push((w[1].0, w[0].1));
        }
        if let Some(&last) = c.points.last() {
            pts.push(last);
            pts.push((budget, last.1));
        }
        let style = if c.zeta {
            colour.stroke_width(2)
        } else {
            colour.stroke_width(1)
        };
        chart
            .draw_series(LineSeries::new(pts, style))
            .map_err(failed(path))?
            .label(format!(
                "ε = {:.1}, ζ {}",
                c.epsilon,
                if c.zeta { "on" } else { "off" }
            ))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], colour));
    }
    chart
        .configure_series_labels()
        .border_style(BLACK)
        .background_style(WHITE)
        .draw()
        .map_err(failed(path))?;
    root.present().map_err(failed(path))?;
    Ok(())
}

const COLORS: [RGBColor; 4] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
];

/// `predict eval --plot`: test trajectories of every moving target at `time`, with the
/// predictor's forecasts and their normalised CP regions, over the workspace and obstacles.
pub fn predictions_svg(
    scenario: &Scenario,
    predictor: &dyn Predictor,
    time: f64,
    count: usize,
    test_seed: u64,
    path: &Path,
) -> Result<(), ReportError> {
    let layout = Layout::for_scenario(scenario);
    let t = (time / layout.dt).round() as usize;
    let w = &scenario.workspace;
    let root = SVGBackend::new(path, (900, 900)).into_drawing_area();
    root.fill(&WHITE).map_err(failed(path))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!(
                "{}: {} predictions at t = {time} s with normalised regions (δ = {})",
                scenario.name,
                predictor.name(),
                scenario.params.delta
            ),
            ("sans-serif", 16),
        )
        .margin(10)
        .x_label_area_size(30)
        .y_label_area_size(40)
        .build_cartesian_2d(w.min.x..w.max.x, w.min.y..w.max.y)
        .map_err(failed(path))?;
    chart
        .configure_mesh()
        .x_desc("x [m]")
        .y_desc("y [m]")
        .draw()
        .map_err(failed(path))?;
    for o in &scenario.obstacles {
        let pts: Vec<(f64, f64)> = o.polygon.iter().map(|p| (p.x, p.y)).collect();
        chart
            .draw_series(std::iter::once(Polygon::new(
                pts,
                RGBColor(200, 200, 200).filled(),
            )))
            .map_err(failed(path))?;
    }
    let block = layout.block;
    for (c, m) in (0..scenario.targets.len())
        .filter(|&m| !scenario.targets[m].is_static())
        .enumerate()
    {
        let color = COLORS[c % COLORS.len()];
        let table = score_table(
            scenario,
            predictor,
            m,
            DATASET_SIZE,
            DEFAULT_DATA_SEED,
            &[t],
        )?;
        let radii = table.radii(0, RegionRule::Normalized, scenario.params.delta);
        let test = DataSet::generate(scenario, m, Split::Test(test_seed), count, 0);
        for (i, y) in test.trajectories.iter().enumerate() {
            let hist = &y[..=t.min(y.len() - 1)];
            let pred = predictor.predict(m, hist, layout.horizon)?;
            let future: Vec<(f64, f64)> = y[t..(t + layout.horizon + 1).min(y.len())]
                .iter()
                .map(|p| (p.x, p.y))
                .collect();
            let past: Vec<(f64, f64)> = hist.iter().map(|p| (p.x, p.y)).collect();
            for (h, p) in pred.iter().enumerate().skip(block - 1).step_by(block) {
                let r = radii[h];
                if r.is_finite() {
                    let ring: Vec<(f64, f64)> = (0..=24)
                        .map(|k| {
                            let a = k as f64 / 24.0 * std::f64::consts::TAU;
                            (p.x + r * a.cos(), p.y + r * a.sin())
                        })
                        .collect();
                    chart
                        .draw_series(std::iter::once(Polygon::new(
                            ring,
                            color.mix(0.06).filled(),
                        )))
                        .map_err(failed(path))?;
                }
            }
            let origin = hist[hist.len() - 1];
            let pred_line: Vec<(f64, f64)> = std::iter::once((origin.x, origin.y))
                .chain(pred.iter().map(|p| (p.x, p.y)))
                .collect();
            chart
                .draw_series(LineSeries::new(past, BLACK.mix(0.6).stroke_width(1)))
                .map_err(failed(path))?;
            let truth = chart
                .draw_series(LineSeries::new(future, color.stroke_width(2)))
                .map_err(failed(path))?;
            if i == 0 {
                let name = scenario.targets[m].name.clone();
                truth
                    .label(format!("{name}: truth (solid), prediction (dashed)"))
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color));
            }
            chart
                .draw_series(DashedLineSeries::new(
                    pred_line,
                    6,
                    4,
                    color.stroke_width(2),
                ))
                .map_err(failed(path))?;
        }
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(failed(path))?;
    root.present().map_err(failed(path))?;
    Ok(())
}
