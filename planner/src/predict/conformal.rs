//! Conformal prediction regions (Lindemann et al. 2023; paper eq. (3)–(4)).
//!
//! For a prediction made at step `t`, the nonconformity score of calibration trajectory `i` at
//! horizon step `h` is `R_h = ‖Y_{t+h} − Ŷ_{t+h|t}‖`. Two region rules give a *joint* guarantee
//! `P(∀h: ‖Y_{t+h} − Ŷ_{t+h|t}‖ ≤ G_h) ≥ 1 − δ`:
//!
//! - [`RegionRule::UnionBound`] (the paper's): per step, `G_h` is the `⌈(K+1)(1−δ/|H|)⌉`-th
//!   smallest of the K scores, +∞ when that rank exceeds K;
//! - [`RegionRule::Normalized`] (Cleaveland, Lee, Pappas, Lindemann 2024): one score per
//!   trajectory, `max_h R_h/σ_h`, with `σ_h` fitted on a separate split; `G_h = q·σ_h` with `q`
//!   the `⌈(K+1)(1−δ)⌉`-th smallest score. Much tighter over long horizons.
//!
//! Radii are calibrated on a grid of prediction times (history lengths vary online); a
//! prediction at step `t` uses the latest grid time not after `t`.

use super::{PredictError, Predictor, Trajectory};

/// Which rule turns calibration scores into radii.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RegionRule {
    /// Per-step quantiles with δ/|H| (the paper's rule).
    UnionBound,
    /// One normalised score per trajectory (tighter).
    Normalized,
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
    let k = scores.len();
    let rank = ((k as f64 + 1.0) * level).ceil() as usize;
    if rank == 0 {
        return 0.0;
    }
    if rank > k {
        f64::INFINITY
    } else {
        scores[rank - 1]
    }
}

/// Scores `R_h`, h = 1..H, of one trajectory for a prediction at step `t`.
fn scores(
    predictor: &dyn Predictor,
    target: usize,
    y: &Trajectory,
    t: usize,
    horizon: usize,
) -> Result<Vec<f64>, PredictError> {
    let t = t.min(y.len() - 1);
    let pred = predictor.predict(target, &y[..=t], horizon)?;
    let last = y[y.len() - 1];
    Ok(pred
        .iter()
        .enumerate()
        .map(|(i, p)| (y.get(t + 1 + i).copied().unwrap_or(last) - p).norm())
        .collect())
}

impl Calibration {
    /// Calibrates target `target` of `predictor` on `cal` (D_cal); the normalised rule fits
    /// `σ_h` on `sigma_split`, a split disjoint from `cal`.
    #[allow(clippy::too_many_arguments)]
    pub fn fit(
        predictor: &dyn Predictor,
        target: usize,
        cal: &[Trajectory],
        sigma_split: &[Trajectory],
        rule: RegionRule,
        delta: f64,
        times: &[usize],
        horizon: usize,
    ) -> Result<Calibration, PredictError> {
        if cal.is_empty() || cal.iter().any(|y| y.is_empty()) {
            return Err(PredictError::Model("calibration set is empty".into()));
        }
        let mut radii = Vec::with_capacity(times.len());
        for &t in times {
            let all: Vec<Vec<f64>> = cal
                .iter()
                .map(|y| scores(predictor, target, y, t, horizon))
                .collect::<Result<_, _>>()?;
            let row = match rule {
                RegionRule::UnionBound => (0..horizon)
                    .map(|h| {
                        let mut col: Vec<f64> = all.iter().map(|s| s[h]).collect();
                        conformal_quantile(&mut col, 1.0 - delta / horizon as f64)
                    })
                    .collect(),
                RegionRule::Normalized => {
                    let sigma = fit_sigma(predictor, target, sigma_split, t, horizon)?;
                    let mut joint: Vec<f64> = all
                        .iter()
                        .map(|s| {
                            s.iter()
                                .zip(&sigma)
                                .map(|(r, sg)| r / sg)
                                .fold(0.0, f64::max)
                        })
                        .collect();
                    let q = conformal_quantile(&mut joint, 1.0 - delta);
                    sigma.iter().map(|s| q * s).collect()
                }
            };
            radii.push(row);
        }
        Ok(Calibration {
            rule,
            delta,
            horizon,
            times: times.to_vec(),
            radii,
        })
    }

    /// Radii for a prediction made at step `t` (the latest grid time not after `t`).
    pub fn radii_at(&self, t: usize) -> &[f64] {
        let k = self.times.iter().rposition(|&g| g <= t).unwrap_or(0);
        &self.radii[k]
    }
}

/// σ_h: mean score per horizon step on a separate split, floored so ratios stay finite.
fn fit_sigma(
    predictor: &dyn Predictor,
    target: usize,
    split: &[Trajectory],
    t: usize,
    horizon: usize,
) -> Result<Vec<f64>, PredictError> {
    if split.is_empty() {
        return Err(PredictError::Model(
            "normalised regions need a non-empty sigma split".into(),
        ));
    }
    let mut sum = vec![0.0; horizon];
    for y in split {
        for (acc, r) in sum
            .iter_mut()
            .zip(scores(predictor, target, y, t, horizon)?)
        {
            *acc += r;
        }
    }
    let floor = 1e-3;
    Ok(sum
        .into_iter()
        .map(|s| (s / split.len() as f64).max(floor))
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantile_rank_rule() {
        // K = 9, level 0.8 → rank ⌈10·0.8⌉ = 8.
        let mut s: Vec<f64> = (1..=9).rev().map(f64::from).collect();
        assert_eq!(conformal_quantile(&mut s, 0.8), 8.0);
        // Rank 10 > K → infinite.
        let mut s: Vec<f64> = (1..=9).map(f64::from).collect();
        assert_eq!(conformal_quantile(&mut s, 0.95), f64::INFINITY);
    }
}
