//! Conformal prediction regions (Lindemann et al. 2023; paper eq. (3)–(4)).
//!
//! For a prediction made at step `t`, the nonconformity score of calibration trajectory `i` at
//! horizon step `h` is `R_h = ‖Y_{t+h} − Ŷ_{t+h|t}‖`. Two region rules give a *joint* guarantee
//! `P(∀h: ‖Y_{t+h} − Ŷ_{t+h|t}‖ ≤ G_h) ≥ 1 − δ`:
//!
//! - [`RegionRule::UnionBound`] (the paper's): the horizon is cut into blocks of `block` steps
//!   (`block = 1`: the paper's per-step rule); per block `j` the score is `max_{h∈j} R_h` and its
//!   radius the `⌈(K+1)(1−δ/|J|)⌉`-th smallest of the K scores (+∞ when that rank exceeds K),
//!   with |J| the number of blocks. Every step of a block gets the block's radius. Blocks keep
//!   δ̄ = δ/|J| large enough for K = 1000 at a 300-step horizon (per step, δ̄ would be 5·10⁻⁴
//!   and every radius infinite).
//! - [`RegionRule::Normalized`] (Cleaveland, Lee, Pappas, Lindemann 2024): one score per
//!   trajectory, `max_h R_h/σ_h`, with `σ_h` (a per-step score quantile) fitted on a separate
//!   split; `G_h = q·σ_h` with `q`
//!   the `⌈(K+1)(1−δ)⌉`-th smallest score. Much tighter over long horizons.
//!
//! Radii are calibrated on a grid of prediction times (history lengths vary online); a
//! prediction at step `t` uses the latest grid time not after `t`. [`ScoreTable`] keeps the
//! sorted scores so that radii at any δ can be drawn later (adaptive conformal inference).

use nalgebra::{Point2, Vector2};

use super::{PredictError, Predictor, Trajectory};

/// Which rule turns calibration scores into radii.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RegionRule {
    /// Per-block quantiles with δ/|J| (the paper's rule).
    UnionBound,
    /// One normalised score per trajectory (tighter).
    Normalized,
}

impl RegionRule {
    /// `union-bound` or `normalized`.
    pub fn name(&self) -> &'static str {
        match self {
            RegionRule::UnionBound => "union-bound",
            RegionRule::Normalized => "normalized",
        }
    }
}

/// Where and how far ahead regions are calibrated.
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrationSpec {
    /// Grid of prediction steps `t`, increasing.
    pub times: Vec<usize>,
    /// Horizon |H| in steps.
    pub horizon: usize,
    /// Steps per union-bound block (1 = per step).
    pub block: usize,
}

/// Calibrated radii of one target for every grid prediction time.
#[derive(Debug, Clone, PartialEq)]
pub struct Calibration {
    /// The rule used.
    pub rule: RegionRule,
    /// Failure probability δ.
    pub delta: f64,
    /// Horizon |H| in steps.
    pub horizon: usize,
    /// Grid of prediction steps `t`, increasing.
    pub times: Vec<usize>,
    /// `radii[k][h-1]`: radius at horizon step `h` for predictions made at `times[k]`.
    pub radii: Vec<Vec<f64>>,
}

/// The `⌈(K+1)·level⌉`-th smallest of the K scores (1-based), or +∞ when that rank exceeds K.
/// Sorts `scores` in place.
pub fn conformal_quantile(scores: &mut [f64], level: f64) -> f64 {
    scores.sort_by(f64::total_cmp);
    sorted_quantile(scores, level)
}

/// [`conformal_quantile`] of scores already sorted increasingly.
pub fn sorted_quantile(sorted: &[f64], level: f64) -> f64 {
    let k = sorted.len();
    let rank = ((k as f64 + 1.0) * level).ceil();
    if rank <= 0.0 {
        return 0.0;
    }
    if rank > k as f64 {
        f64::INFINITY
    } else {
        sorted[rank as usize - 1]
    }
}

/// Errors `Y_{t+h} − Ŷ_{t+h|t}`, h = 1..H, of every trajectory for a prediction at step `t`
/// (one batched call to the predictor). A trajectory shorter than `t + H + 1` is held at its
/// last position.
pub fn error_rows(
    predictor: &dyn Predictor,
    target: usize,
    trajectories: &[Trajectory],
    t: usize,
    horizon: usize,
) -> Result<Vec<Vec<Vector2<f64>>>, PredictError> {
    Ok(
        forecasts_and_errors(predictor, target, trajectories, t, horizon)?
            .into_iter()
            .map(|(_, errors)| errors)
            .collect(),
    )
}

/// Per trajectory, the forecast `Ŷ_{t+1..t+H|t}` and its errors (see [`error_rows`]).
#[allow(clippy::type_complexity)]
pub fn forecasts_and_errors(
    predictor: &dyn Predictor,
    target: usize,
    trajectories: &[Trajectory],
    t: usize,
    horizon: usize,
) -> Result<Vec<(Vec<Point2<f64>>, Vec<Vector2<f64>>)>, PredictError> {
    let histories: Vec<&[Point2<f64>]> = trajectories
        .iter()
        .map(|y| &y[..=t.min(y.len() - 1)])
        .collect();
    let preds = predictor.predict_batch(target, &histories, horizon)?;
    Ok(trajectories
        .iter()
        .zip(preds)
        .map(|(y, pred)| {
            let t = t.min(y.len() - 1);
            let last = y[y.len() - 1];
            let errors = pred
                .iter()
                .enumerate()
                .map(|(i, p)| y.get(t + 1 + i).copied().unwrap_or(last) - p)
                .collect();
            (pred, errors)
        })
        .collect())
}

/// Scores `R_h = ‖Y_{t+h} − Ŷ_{t+h|t}‖`, h = 1..H, of every trajectory for a prediction at
/// step `t` (the norms of [`error_rows`]).
pub fn score_rows(
    predictor: &dyn Predictor,
    target: usize,
    trajectories: &[Trajectory],
    t: usize,
    horizon: usize,
) -> Result<Vec<Vec<f64>>, PredictError> {
    Ok(error_rows(predictor, target, trajectories, t, horizon)?
        .into_iter()
        .map(|row| row.iter().map(|e| e.norm()).collect())
        .collect())
}

/// Sorted calibration scores of one target at every grid time, for both rules: radii at any
/// δ without predicting again.
#[derive(Debug, Clone, PartialEq)]
pub struct ScoreTable {
    /// The grid and horizon.
    pub spec: CalibrationSpec,
    /// `blocks[k][j]`: sorted block-max scores of block `j` at `times[k]`.
    blocks: Vec<Vec<Vec<f64>>>,
    /// `sigma[k][h-1]`: σ_h at `times[k]`.
    sigma: Vec<Vec<f64>>,
    /// `joint[k]`: sorted normalised joint scores at `times[k]`.
    joint: Vec<Vec<f64>>,
}

impl ScoreTable {
    /// Scores `cal` (D_cal) for target `target` of `predictor`; σ_h is fitted on
    /// `sigma_split`, a split disjoint from `cal`.
    pub fn fit(
        predictor: &dyn Predictor,
        target: usize,
        cal: &[Trajectory],
        sigma_split: &[Trajectory],
        spec: &CalibrationSpec,
    ) -> Result<ScoreTable, PredictError> {
        if cal.is_empty() || cal.iter().any(|y| y.is_empty()) {
            return Err(PredictError::Model("calibration set is empty".into()));
        }
        if sigma_split.is_empty() || sigma_split.iter().any(|y| y.is_empty()) {
            return Err(PredictError::Model(
                "normalised regions need a non-empty sigma split".into(),
            ));
        }
        if spec.horizon == 0 || spec.block == 0 || spec.times.is_empty() {
            return Err(PredictError::Model(
                "calibration needs a horizon, a block size and prediction times".into(),
            ));
        }
        let (h, b) = (spec.horizon, spec.block);
        let n_blocks = h.div_ceil(b);
        let mut table = ScoreTable {
            spec: spec.clone(),
            blocks: Vec::new(),
            sigma: Vec::new(),
            joint: Vec::new(),
        };
        for &t in &spec.times {
            let rows = score_rows(predictor, target, cal, t, h)?;
            let mut blocks: Vec<Vec<f64>> = (0..n_blocks)
                .map(|j| {
                    rows.iter()
                        .map(|r| {
                            r[j * b..((j + 1) * b).min(h)]
                                .iter()
                                .fold(0.0f64, |a, &x| a.max(x))
                        })
                        .collect()
                })
                .collect();
            for col in &mut blocks {
                col.sort_by(f64::total_cmp);
            }
            let sigma = fit_sigma(&score_rows(predictor, target, sigma_split, t, h)?, h);
            let mut joint: Vec<f64> = rows
                .iter()
                .map(|r| r.iter().zip(&sigma).map(|(x, s)| x / s).fold(0.0, f64::max))
                .collect();
            joint.sort_by(f64::total_cmp);
            table.blocks.push(blocks);
            table.sigma.push(sigma);
            table.joint.push(joint);
        }
        Ok(table)
    }

    /// Number of calibration trajectories K.
    pub fn size(&self) -> usize {
        self.joint.first().map_or(0, Vec::len)
    }

    /// Index of the grid time used for a prediction at step `t`.
    pub fn time_index(&self, t: usize) -> usize {
        self.spec.times.iter().rposition(|&g| g <= t).unwrap_or(0)
    }

    /// Radii (one per horizon step) at grid time index `k` for failure probability `delta`
    /// (δ ≤ 0 gives +∞ everywhere, δ ≥ 1 zero).
    pub fn radii(&self, k: usize, rule: RegionRule, delta: f64) -> Vec<f64> {
        let (h, b) = (self.spec.horizon, self.spec.block);
        match rule {
            RegionRule::UnionBound => {
                let level = 1.0 - delta / self.blocks[k].len() as f64;
                let per_block: Vec<f64> = self.blocks[k]
                    .iter()
                    .map(|col| sorted_quantile(col, level))
                    .collect();
                (0..h).map(|i| per_block[i / b]).collect()
            }
            RegionRule::Normalized => {
                let q = sorted_quantile(&self.joint[k], 1.0 - delta);
                self.sigma[k].iter().map(|s| q * s).collect()
            }
        }
    }

    /// The smallest failure level whose radii at `times[k]` are all finite under `rule`: with
    /// K scores, a level below `B/(K+1)` (B blocks; 1 for the joint score) asks for a rank
    /// beyond the largest score.
    pub fn min_finite_delta(&self, k: usize, rule: RegionRule) -> f64 {
        let parts = match rule {
            RegionRule::UnionBound => self.blocks[k].len(),
            RegionRule::Normalized => 1,
        };
        // A hair above the edge so that ⌈(K+1)(1 − δ/B)⌉ rounds to K, not K + 1.
        (parts as f64 / (self.size() as f64 + 1.0)) * (1.0 + 1e-9)
    }

    /// The calibration of `rule` at `delta` over the whole grid.
    pub fn calibration(&self, rule: RegionRule, delta: f64) -> Calibration {
        Calibration {
            rule,
            delta,
            horizon: self.spec.horizon,
            times: self.spec.times.clone(),
            radii: (0..self.spec.times.len())
                .map(|k| self.radii(k, rule, delta))
                .collect(),
        }
    }
}

impl Calibration {
    /// The regions of a static target (or one without data): zero radii everywhere.
    pub fn zero(rule: RegionRule, delta: f64, horizon: usize, times: Vec<usize>) -> Calibration {
        Calibration {
            rule,
            delta,
            horizon,
            radii: vec![vec![0.0; horizon]; times.len()],
            times,
        }
    }

    /// The worst-case regions of a target without a motion model that moves at most
    /// `max_speed` (m/s) and is predicted by constant velocity over `dt`-second steps: the
    /// target is within `v·h·dt` of its last position and the forecast (a velocity estimate
    /// no faster than the target) within as much again, so `radii[k][h-1] = 2·v·h·dt` covers
    /// it always. Nothing is calibrated: there are no trajectories to calibrate on.
    pub fn reachable(
        rule: RegionRule,
        delta: f64,
        horizon: usize,
        times: Vec<usize>,
        max_speed: f64,
        dt: f64,
    ) -> Calibration {
        let radii: Vec<f64> = (1..=horizon)
            .map(|h| 2.0 * max_speed * h as f64 * dt)
            .collect();
        Calibration {
            rule,
            delta,
            horizon,
            radii: vec![radii; times.len()],
            times,
        }
    }

    /// Calibrates target `target` of `predictor` on `cal` (D_cal); the normalised rule fits
    /// `σ_h` on `sigma_split`, a split disjoint from `cal`.
    pub fn fit(
        predictor: &dyn Predictor,
        target: usize,
        cal: &[Trajectory],
        sigma_split: &[Trajectory],
        rule: RegionRule,
        delta: f64,
        spec: &CalibrationSpec,
    ) -> Result<Calibration, PredictError> {
        Ok(ScoreTable::fit(predictor, target, cal, sigma_split, spec)?.calibration(rule, delta))
    }

    /// Radii for a prediction made at step `t` (the latest grid time not after `t`).
    pub fn radii_at(&self, t: usize) -> &[f64] {
        let k = self.times.iter().rposition(|&g| g <= t).unwrap_or(0);
        &self.radii[k]
    }
}

/// Level of the per-step quantile used as σ_h.
const SIGMA_LEVEL: f64 = 0.9;

/// σ_h: the [`SIGMA_LEVEL`] quantile of the scores per horizon step on a separate split (the
/// shape of a typical bad error over the horizon), floored at 1 % of its largest value (and
/// 10⁻³ m) so that near-exact early steps do not dominate the joint score.
fn fit_sigma(rows: &[Vec<f64>], horizon: usize) -> Vec<f64> {
    let sigma: Vec<f64> = (0..horizon)
        .map(|h| {
            let mut col: Vec<f64> = rows.iter().map(|r| r[h]).collect();
            col.sort_by(f64::total_cmp);
            col[((col.len() as f64 * SIGMA_LEVEL) as usize).min(col.len() - 1)]
        })
        .collect();
    let floor = (0.01 * sigma.iter().fold(0.0f64, |a, &b| a.max(b))).max(1e-3);
    sigma.into_iter().map(|s| s.max(floor)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::predict::ConstantVelocity;

    #[test]
    fn worst_case_regions_cover_any_path_no_faster_than_the_top_speed() {
        let (v, dt, horizon) = (1.5, 0.5, 12);
        let cal = Calibration::reachable(RegionRule::Normalized, 0.05, horizon, vec![0, 4], v, dt);
        let radii = cal.radii_at(7).to_vec();
        assert_eq!(radii.len(), horizon);
        assert!((radii[0] - 2.0 * v * dt).abs() < 1e-12);
        // Paths that turn and change speed at random (a fixed LCG), never faster than v.
        let mut state = 7u64;
        let mut unit = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        for _ in 0..200 {
            let mut path = vec![Point2::new(0.0, 0.0)];
            for _ in 0..(10 + horizon) {
                let (a, r) = (unit() * std::f64::consts::TAU, unit() * v * dt);
                let last = path[path.len() - 1];
                path.push(last + nalgebra::Vector2::new(a.cos(), a.sin()) * r);
            }
            let (seen, future) = path.split_at(10);
            let forecast = ConstantVelocity::default()
                .predict(0, seen, horizon)
                .unwrap();
            for (h, (p, q)) in forecast.iter().zip(future).enumerate() {
                assert!(
                    (p - q).norm() <= radii[h] + 1e-9,
                    "step {h}: {}",
                    (p - q).norm()
                );
            }
        }
    }

    #[test]
    fn quantile_rank_rule() {
        // K = 9, level 0.8 → rank ⌈10·0.8⌉ = 8.
        let mut s: Vec<f64> = (1..=9).rev().map(f64::from).collect();
        assert_eq!(conformal_quantile(&mut s, 0.8), 8.0);
        // Rank 10 > K → infinite.
        let mut s: Vec<f64> = (1..=9).map(f64::from).collect();
        assert_eq!(conformal_quantile(&mut s, 0.95), f64::INFINITY);
        assert_eq!(sorted_quantile(&s, 0.0), 0.0);
    }

    #[test]
    fn union_bound_blocks_share_the_block_max_quantile() {
        // Straight lines at speed i/10 (i = 1..=19): CV is exact, so scores are zero; then
        // perturb the truth after step 2 so errors grow with the horizon.
        let trajs: Vec<Trajectory> = (1..=19)
            .map(|i| {
                (0..12)
                    .map(|k| {
                        let bump = if k > 2 {
                            (k - 2) as f64 * i as f64 * 0.01
                        } else {
                            0.0
                        };
                        Point2::new(k as f64, bump)
                    })
                    .collect()
            })
            .collect();
        let spec = CalibrationSpec {
            times: vec![2],
            horizon: 6,
            block: 3,
        };
        let table =
            ScoreTable::fit(&ConstantVelocity::default(), 0, &trajs, &trajs, &spec).expect("fits");
        let r = table.radii(0, RegionRule::UnionBound, 0.2);
        // Two blocks → level 0.9 → rank ⌈20·0.9⌉ = 18 of 19: the 18th smallest block max.
        assert_eq!(r[0], r[2]);
        assert_eq!(r[3], r[5]);
        assert!((r[2] - 0.03 * 18.0).abs() < 1e-9, "{r:?}");
        assert!((r[5] - 0.06 * 18.0).abs() < 1e-9, "{r:?}");
        assert!(table.radii(0, RegionRule::Normalized, 0.0)[0].is_infinite());
    }
}
