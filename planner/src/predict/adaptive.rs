//! Adaptive conformal inference (Gibbs & Candès 2021) for targets whose motion departs from
//! the training distribution.
//!
//! Fixed regions keep δ: when the test distribution shifts (say, faster targets), their realised
//! coverage falls below 1 − δ and stays there. ACI tracks a working failure level δ_t and, after
//! each checked prediction, updates `δ_{t+1} = δ_t + γ (δ − err_t)` with `err_t = 1` when the
//! truth left the region. Misses shrink δ_t (larger radii), hits grow it. Whatever the data, the
//! long-run miss rate over T checks stays within `(max(δ_1, 1 − δ_1) + γ)/(γ T)` of δ. Radii at
//! δ_t come from the calibration scores ([`ScoreTable`]); δ_t ≤ 0 means infinite radii.

use super::{RegionRule, ScoreTable};

/// Regions of one target whose failure level adapts to the realised coverage.
#[derive(Debug, Clone)]
pub struct AdaptiveRegions {
    table: ScoreTable,
    rule: RegionRule,
    target_delta: f64,
    gamma: f64,
    delta_t: f64,
    checks: usize,
    misses: usize,
}

impl AdaptiveRegions {
    /// ACI over `table` for `rule`, aiming at coverage 1 − `delta` with step size `gamma`
    /// (0.005–0.05 are usual; larger adapts faster and oscillates more).
    pub fn new(table: ScoreTable, rule: RegionRule, delta: f64, gamma: f64) -> AdaptiveRegions {
        AdaptiveRegions {
            table,
            rule,
            target_delta: delta,
            gamma,
            delta_t: delta,
            checks: 0,
            misses: 0,
        }
    }

    /// The current working level δ_t.
    pub fn delta_now(&self) -> f64 {
        self.delta_t
    }

    /// Radii (one per horizon step) for a prediction made at step `t` at the current level.
    pub fn radii_at(&self, t: usize) -> Vec<f64> {
        self.table
            .radii(self.table.time_index(t), self.rule, self.delta_t)
    }

    /// Radii for planning at step `t`. Above the smallest level whose radii are finite (the
    /// floor, [`ScoreTable::min_finite_delta`]) these are [`Self::radii_at`]. Below it ACI
    /// itself would use infinite regions, which a planner cannot (every subtask on the target
    /// would look unreachable), so the widest finite radii are inflated by
    /// `exp((floor − δ_t)/δ)`: the radius keeps growing as δ_t falls, δ_t stays bounded once
    /// the regions cover the shifted motion, and ACI's long-run miss-rate bound holds.
    pub fn planning_radii_at(&self, t: usize) -> Vec<f64> {
        let k = self.table.time_index(t);
        let floor = self.table.min_finite_delta(k, self.rule);
        let radii = self.table.radii(k, self.rule, self.delta_t.max(floor));
        let inflation = ((floor - self.delta_t).max(0.0) / self.target_delta).exp();
        radii.into_iter().map(|r| r * inflation).collect()
    }

    /// Checks fed back so far.
    pub fn checks(&self) -> usize {
        self.checks
    }

    /// Feeds back whether the truth stayed inside the region of one prediction.
    pub fn update(&mut self, covered: bool) {
        let err = if covered { 0.0 } else { 1.0 };
        self.checks += 1;
        self.misses += usize::from(!covered);
        self.delta_t += self.gamma * (self.target_delta - err);
    }

    /// Realised coverage so far (1 before any check).
    pub fn realized_coverage(&self) -> f64 {
        if self.checks == 0 {
            1.0
        } else {
            1.0 - self.misses as f64 / self.checks as f64
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::predict::{CalibrationSpec, ConstantVelocity};
    use nalgebra::Point2;

    #[test]
    fn misses_widen_and_hits_narrow_the_regions() {
        let trajs: Vec<Vec<Point2<f64>>> = (1..=30)
            .map(|i| {
                (0..8)
                    .map(|k| Point2::new(k as f64, (k * k * i) as f64 * 0.01))
                    .collect()
            })
            .collect();
        let spec = CalibrationSpec {
            times: vec![3],
            horizon: 3,
            block: 3,
        };
        let table =
            ScoreTable::fit(&ConstantVelocity::default(), 0, &trajs, &trajs, &spec).expect("fits");
        let mut aci = AdaptiveRegions::new(table, RegionRule::Normalized, 0.2, 0.05);
        let r0 = aci.radii_at(3)[0];
        aci.update(false);
        assert!(aci.delta_now() < 0.2);
        assert!(aci.radii_at(3)[0] >= r0);
        for _ in 0..10 {
            aci.update(true);
        }
        assert!(aci.delta_now() > 0.2);
        assert!(aci.radii_at(3)[0] <= r0);
        assert!((aci.realized_coverage() - 10.0 / 11.0).abs() < 1e-12);
    }

    #[test]
    fn planning_radii_stay_finite_and_grow_when_the_level_runs_out() {
        let trajs: Vec<Vec<Point2<f64>>> = (1..=20)
            .map(|i| {
                (0..8)
                    .map(|k| Point2::new(k as f64, (k * k * i) as f64 * 0.02))
                    .collect()
            })
            .collect();
        let spec = CalibrationSpec {
            times: vec![3],
            horizon: 4,
            block: 2,
        };
        for rule in [RegionRule::Normalized, RegionRule::UnionBound] {
            let table = ScoreTable::fit(&ConstantVelocity::default(), 0, &trajs, &trajs, &spec)
                .expect("fits");
            let widest = table.radii(0, rule, table.min_finite_delta(0, rule));
            assert!(widest.iter().all(|r| r.is_finite()), "{rule:?}: {widest:?}");
            // Just below the edge the radii are infinite.
            let beyond = table.radii(0, rule, table.min_finite_delta(0, rule) * 0.98);
            assert!(
                beyond.iter().any(|r| r.is_infinite()),
                "{rule:?}: {beyond:?}"
            );
            let mut aci = AdaptiveRegions::new(table, rule, 0.15, 0.2);
            for _ in 0..20 {
                aci.update(false);
            }
            assert!(aci.delta_now() < 0.0);
            assert!(aci.radii_at(3).iter().all(|r| r.is_infinite()));
            // Below the floor the widest radii grow, and keep growing with more misses.
            let inflated = aci.planning_radii_at(3);
            assert!(
                inflated.iter().all(|r| r.is_finite()),
                "{rule:?}: {inflated:?}"
            );
            assert!(
                inflated.iter().zip(&widest).all(|(a, w)| a >= w) && inflated != widest,
                "{rule:?}: {inflated:?} vs {widest:?}"
            );
            aci.update(false);
            let more = aci.planning_radii_at(3);
            assert!(more.iter().zip(&inflated).all(|(a, b)| a >= b) && more != inflated);
        }
    }
}
