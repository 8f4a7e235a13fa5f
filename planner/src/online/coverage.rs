//! Online coverage monitoring: every few seconds each moving target's forecast is remembered,
//! and as the truth arrives the loop counts whether the target stayed inside its CP region
//! (per checked step, and jointly over the prediction). With adaptive conformal inference
//! (ACI), each resolved prediction also moves that target's working failure level.

use nalgebra::Point2;

use crate::predict::{AdaptiveRegions, Forecast};

/// A prediction is checked every this many seconds…
const COVERAGE_PERIOD: f64 = 5.0;
/// …over its first this many seconds…
const COVERAGE_HORIZON: f64 = 30.0;
/// …at steps this many seconds apart.
const COVERAGE_SPACING: f64 = 5.0;

/// A prediction whose region is checked against the truth as it arrives.
#[derive(Debug, Clone)]
struct PendingPrediction {
    target: usize,
    /// (step, predicted centre, radius), by increasing step.
    checks: Vec<(usize, Point2<f64>, f64)>,
    /// Every step checked so far stayed inside.
    inside: bool,
}

/// Realised coverage counts per target and the adaptive regions they drive.
#[derive(Debug, Clone)]
pub(super) struct CoverageMonitor {
    /// Per target: (steps inside, steps checked).
    steps: Vec<(usize, usize)>,
    /// Per target: (predictions inside at every checked step, predictions resolved).
    joint: Vec<(usize, usize)>,
    pending: Vec<PendingPrediction>,
    /// Per target: adaptive regions when ACI is on (None: static target or fixed regions).
    adaptive: Vec<Option<AdaptiveRegions>>,
}

impl CoverageMonitor {
    /// A monitor for `targets` targets with the given adaptive regions (empty: ACI off).
    pub(super) fn new(targets: usize, adaptive: Vec<Option<AdaptiveRegions>>) -> Self {
        CoverageMonitor {
            steps: vec![(0, 0); targets],
            joint: vec![(0, 0); targets],
            pending: Vec::new(),
            adaptive,
        }
    }

    /// Target `m`'s adaptive regions, if ACI is on for it.
    pub(super) fn adaptive(&self, m: usize) -> Option<&AdaptiveRegions> {
        self.adaptive.get(m).and_then(Option::as_ref)
    }

    /// Forgets the pending predictions of target `m` (its track restarted after a jump).
    pub(super) fn forget(&mut self, m: usize) {
        self.pending.retain(|c| c.target != m);
    }

    /// Checks the predictions due at step `k` against the targets' histories; a prediction is resolved once its last checked step arrived.
    pub(super) fn resolve(&mut self, k: usize, targets: &super::TargetBook) {
        let mut still = Vec::new();
        for mut p in std::mem::take(&mut self.pending) {
            let m = p.target;
            for &(due, centre, radius) in &p.checks {
                if due == k {
                    // The history may have restarted after a jump: no truth, no check.
                    let Some(truth) = targets.at_step(super::TargetId(m), k) else {
                        continue;
                    };
                    let inside = (truth - centre).norm() <= radius;
                    self.steps[m].0 += usize::from(inside);
                    self.steps[m].1 += 1;
                    p.inside &= inside;
                }
            }
            if p.checks.last().is_some_and(|c| c.0 > k) {
                still.push(p);
                continue;
            }
            self.joint[m].0 += usize::from(p.inside);
            self.joint[m].1 += 1;
            if let Some(Some(aci)) = self.adaptive.get_mut(m) {
                aci.update(p.inside);
            }
        }
        self.pending = still;
    }

    /// Whether step `k` (steps of `dt` s) is one at which forecasts are remembered.
    pub(super) fn due(k: usize, dt: f64) -> bool {
        k.is_multiple_of(((COVERAGE_PERIOD / dt).round() as usize).max(1))
    }

    /// Remembers the forecasts made at step `k` of the targets `watched` says to check, over
    /// the first [`COVERAGE_HORIZON`] s of a `horizon`-step prediction.
    pub(super) fn remember(
        &mut self,
        k: usize,
        dt: f64,
        horizon: usize,
        forecasts: &[Forecast],
        watched: impl Fn(usize) -> bool,
    ) {
        let horizon = horizon.min((COVERAGE_HORIZON / dt).round() as usize);
        for (m, f) in forecasts.iter().enumerate() {
            if !watched(m) {
                continue;
            }
            let checks = (1..=horizon)
                .step_by(((COVERAGE_SPACING / dt).round() as usize).max(1))
                .map(|h| (k + h, f.path[h - 1], f.radius[h - 1]))
                .collect();
            self.pending.push(PendingPrediction {
                target: m,
                checks,
                inside: true,
            });
        }
    }

    /// (name, steps inside / steps checked) per target with at least one check.
    pub(super) fn step_coverage(&self, names: &[String]) -> Vec<(String, f64)> {
        fractions(&self.steps, names)
    }

    /// (name, predictions inside / predictions resolved) per target with at least one.
    pub(super) fn joint_coverage(&self, names: &[String]) -> Vec<(String, f64)> {
        fractions(&self.joint, names)
    }

    /// (name, working failure level δ_t) of every target with adaptive regions.
    pub(super) fn adaptive_delta(&self, names: &[String]) -> Vec<(String, f64)> {
        self.adaptive
            .iter()
            .zip(names)
            .filter_map(|(a, name)| a.as_ref().map(|a| (name.clone(), a.delta_now())))
            .collect()
    }
}

fn fractions(counts: &[(usize, usize)], names: &[String]) -> Vec<(String, f64)> {
    counts
        .iter()
        .zip(names)
        .filter(|(c, _)| c.1 > 0)
        .map(|(c, name)| (name.clone(), c.0 as f64 / c.1 as f64))
        .collect()
}
