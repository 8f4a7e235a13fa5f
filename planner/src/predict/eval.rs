//! Calibration and evaluation of a scene's predictor on its data sets: ADE, FDE, mean radius
//! and empirical joint coverage on fresh test trajectories, and the distribution-shift
//! experiment of adaptive conformal inference.
//!
//! Prediction times are the layout's [`Layout::eval_times`] (every 10 s within the first
//! horizon). Coverage of one (trajectory, time) pair is *joint*: the truth stays inside the
//! region at every horizon step. Reported coverage pools all pairs; `worst_time_*` is the
//! lowest per-time coverage.

use super::dataset::{DATASET_SIZE, DEFAULT_DATA_SEED, DataSet, Layout, Split};
use super::{
    AdaptiveRegions, Calibration, CalibrationSpec, PredictError, Predictor, RegionRule, ScoreTable,
};
use crate::scene::Scenario;
use rayon::prelude::*;

/// Size of the σ split of normalised regions (the first trajectories of D_tra).
pub const SIGMA_SPLIT: usize = 500;

/// Calibration scores of target `m`: D_cal (`size` trajectories) scored at `times`, σ fitted on
/// the first [`SIGMA_SPLIT`] trajectories of D_tra.
pub fn score_table(
    scenario: &Scenario,
    predictor: &dyn Predictor,
    m: usize,
    size: usize,
    data_seed: u64,
    times: &[usize],
) -> Result<ScoreTable, PredictError> {
    let layout = Layout::for_scenario(scenario);
    let cal = DataSet::generate(scenario, m, Split::Calibration, size, data_seed);
    let sigma = DataSet::generate(scenario, m, Split::Train, SIGMA_SPLIT.min(size), data_seed);
    let spec = CalibrationSpec {
        times: times.to_vec(),
        horizon: layout.horizon,
        block: layout.block,
    };
    ScoreTable::fit(predictor, m, &cal.trajectories, &sigma.trajectories, &spec)
}

/// Evaluation settings.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalOptions {
    /// Failure probability δ.
    pub delta: f64,
    /// Seed of the fresh test trajectories.
    pub test_seed: u64,
    /// Test trajectories per target.
    pub test_count: usize,
    /// Calibration trajectories K.
    pub cal_size: usize,
    /// Base seed of D_tra/D_cal.
    pub data_seed: u64,
}

impl Default for EvalOptions {
    fn default() -> Self {
        EvalOptions {
            delta: 0.15,
            test_seed: 1,
            test_count: 500,
            cal_size: DATASET_SIZE,
            data_seed: DEFAULT_DATA_SEED,
        }
    }
}

/// Figures of one target.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct TargetEval {
    /// Target name.
    pub name: String,
    /// Average displacement error, m (over test trajectories, prediction times, horizon steps).
    pub ade: f64,
    /// Final displacement error (horizon step H), m.
    pub fde: f64,
    /// Joint coverage of union-bound regions (pooled over prediction times).
    pub coverage: f64,
    /// Joint coverage of normalised regions.
    pub coverage_normalized: f64,
    /// Lowest per-time coverage, union bound.
    pub worst_time_coverage: f64,
    /// Lowest per-time coverage, normalised.
    pub worst_time_coverage_normalized: f64,
    /// Mean union-bound radius, m (JSON null when some radius is infinite).
    pub mean_radius: f64,
    /// Mean normalised radius, m.
    pub mean_radius_normalized: f64,
    /// Test trajectories.
    pub test_count: usize,
    /// Prediction times per trajectory.
    pub times: usize,
}

/// Evaluates target `m` (a moving target) of `scenario`.
pub fn evaluate_target(
    scenario: &Scenario,
    predictor: &dyn Predictor,
    m: usize,
    opts: &EvalOptions,
) -> Result<TargetEval, PredictError> {
    let mut out = evaluate_target_deltas(scenario, predictor, m, opts, &[opts.delta])?;
    Ok(out.remove(0))
}

/// Like [`evaluate_target`] for several δ at once (one calibration, one pass of predictions;
/// `opts.delta` is ignored).
pub fn evaluate_target_deltas(
    scenario: &Scenario,
    predictor: &dyn Predictor,
    m: usize,
    opts: &EvalOptions,
    deltas: &[f64],
) -> Result<Vec<TargetEval>, PredictError> {
    let layout = Layout::for_scenario(scenario);
    let times = layout.eval_times();
    let table = score_table(
        scenario,
        predictor,
        m,
        opts.cal_size,
        opts.data_seed,
        &times,
    )?;
    let test = DataSet::generate(scenario, m, Split::Test(opts.test_seed), opts.test_count, 0);
    let h = layout.horizon;
    let rules = [RegionRule::UnionBound, RegionRule::Normalized];
    let nd = deltas.len();
    let mut inside = vec![[0usize; 2]; nd];
    let mut worst = vec![[1.0f64; 2]; nd];
    let mut radius_sum = vec![[0.0f64; 2]; nd];
    let (mut ade, mut fde) = (0.0, 0.0);
    for (k, &t) in times.iter().enumerate() {
        let rows = super::conformal::score_rows(predictor, m, &test.trajectories, t, h)?;
        for row in &rows {
            ade += row.iter().sum::<f64>();
            fde += row[h - 1];
        }
        for (d, &delta) in deltas.iter().enumerate() {
            for (i, &rule) in rules.iter().enumerate() {
                let r = table.radii(k, rule, delta);
                radius_sum[d][i] += r.iter().sum::<f64>();
                let here = rows
                    .iter()
                    .filter(|row| row.iter().zip(&r).all(|(e, g)| e <= g))
                    .count();
                inside[d][i] += here;
                worst[d][i] = worst[d][i].min(here as f64 / rows.len().max(1) as f64);
            }
        }
    }
    let pairs = (times.len() * test.trajectories.len()).max(1) as f64;
    Ok((0..nd)
        .map(|d| TargetEval {
            name: scenario.targets[m].name.clone(),
            ade: ade / (pairs * h as f64),
            fde: fde / pairs,
            coverage: inside[d][0] as f64 / pairs,
            coverage_normalized: inside[d][1] as f64 / pairs,
            worst_time_coverage: worst[d][0],
            worst_time_coverage_normalized: worst[d][1],
            mean_radius: radius_sum[d][0] / (times.len() * h) as f64,
            mean_radius_normalized: radius_sum[d][1] / (times.len() * h) as f64,
            test_count: test.trajectories.len(),
            times: times.len(),
        })
        .collect())
}

/// Evaluates every moving target; `progress` hears each target's name before it starts.
pub fn evaluate_scene(
    scenario: &Scenario,
    predictor: &dyn Predictor,
    opts: &EvalOptions,
    progress: &mut dyn FnMut(&str),
) -> Result<Vec<TargetEval>, PredictError> {
    // Targets without a motion model have no ground truth to evaluate against.
    (0..scenario.targets.len())
        .filter(|&m| scenario.targets[m].moves_by_model())
        .map(|m| {
            progress(&scenario.targets[m].name);
            evaluate_target(scenario, predictor, m, opts)
        })
        .collect()
}

/// Prediction times of the shift experiment: every 10 s over the first 100 s (while the
/// targets of the embedded scenes still move; later they rest and every region covers).
pub fn shift_times(layout: &Layout) -> Vec<usize> {
    let stop = ((100.0 / layout.dt).round() as usize).min(layout.horizon);
    layout
        .eval_times()
        .into_iter()
        .filter(|&t| t <= stop)
        .collect()
}

/// Outcome of the distribution-shift experiment.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ShiftResult {
    /// Realised joint coverage with fixed regions at δ.
    pub fixed: f64,
    /// Realised joint coverage with ACI.
    pub adaptive: f64,
    /// ACI's final working level δ_t.
    pub final_delta: f64,
    /// Predictions checked.
    pub checks: usize,
}

/// Streams `count` test trajectories drawn with speeds × `speed_factor` (a shifted
/// distribution) past regions calibrated on the unshifted D_cal: trajectory `i` is predicted
/// at `times[i % times.len()]`, checked jointly over the horizon, and fed back to ACI
/// (step size `gamma`) before the next one.
#[allow(clippy::too_many_arguments)]
pub fn shift_experiment(
    scenario: &Scenario,
    predictor: &dyn Predictor,
    m: usize,
    rule: RegionRule,
    delta: f64,
    gamma: f64,
    speed_factor: f64,
    count: usize,
    test_seed: u64,
    times: &[usize],
) -> Result<ShiftResult, PredictError> {
    let layout = Layout::for_scenario(scenario);
    let table = score_table(
        scenario,
        predictor,
        m,
        DATASET_SIZE,
        DEFAULT_DATA_SEED,
        times,
    )?;
    let test = DataSet::generate_with(scenario, m, Split::Test(test_seed), count, 0, speed_factor);
    let fixed_cal = table.calibration(rule, delta);
    let mut aci = AdaptiveRegions::new(table, rule, delta, gamma);
    let mut fixed_inside = 0usize;
    for (i, y) in test.trajectories.iter().enumerate() {
        let t = times[i % times.len()];
        let row =
            super::conformal::score_rows(predictor, m, std::slice::from_ref(y), t, layout.horizon)?
                .pop()
                .unwrap_or_default();
        let covered = |r: &[f64]| row.iter().zip(r).all(|(e, g)| e <= g);
        fixed_inside += usize::from(covered(fixed_cal.radii_at(t)));
        let ok = covered(&aci.radii_at(t));
        aci.update(ok);
    }
    Ok(ShiftResult {
        fixed: fixed_inside as f64 / count.max(1) as f64,
        adaptive: aci.realized_coverage(),
        final_delta: aci.delta_now(),
        checks: count,
    })
}

/// Builds the predictor's calibration for every target of a scene (normalised or union-bound
/// regions at the scene's δ on `size` trajectories of D_cal, σ fitted on D_tra, on the
/// [`super::Layout`] grid of prediction times; static targets get zero radii).
pub fn calibrate_scene(
    scenario: &Scenario,
    predictor: &dyn Predictor,
    rule: RegionRule,
    size: usize,
    horizon: usize,
) -> Result<Vec<Calibration>, super::PredictError> {
    let layout = super::Layout::for_scenario(scenario);
    if horizon != layout.horizon {
        return Err(super::PredictError::Model(format!(
            "calibration horizon {horizon} differs from the scene's {}",
            layout.horizon
        )));
    }
    // One target's calibration does not depend on another's: they run in parallel, and
    // collect in target order.
    (0..scenario.targets.len())
        .into_par_iter()
        .map(|m| {
            if scenario.targets[m].is_static() {
                return Ok(Calibration::zero(
                    rule,
                    scenario.params.delta,
                    horizon,
                    layout.times.clone(),
                ));
            }
            if let crate::scene::Motion::Unknown { max_speed, .. } = scenario.targets[m].motion {
                return Ok(Calibration::reachable(
                    rule,
                    scenario.params.delta,
                    horizon,
                    layout.times.clone(),
                    max_speed,
                    scenario.params.dt,
                ));
            }
            super::eval::score_table(
                scenario,
                predictor,
                m,
                size,
                super::dataset::DEFAULT_DATA_SEED,
                &layout.times,
            )
            .map(|t| t.calibration(rule, scenario.params.delta))
        })
        .collect()
}
