//! The forecaster: the predictor, its calibration (fixed or adaptive regions), the residual
//! banks, and the online coverage monitor that checks its regions against the truth.

use super::coverage::CoverageMonitor;
use super::{OnlineError, RunOptions, Sampling, TargetBook, TargetId, recent_top_speed};
use crate::predict::{Calibration, Forecast, Predictor};
use crate::scene::Scenario;

/// Turns target histories into forecasts, and checks their regions as the truth arrives.
pub struct Forecaster<'a> {
    predictor: Box<dyn Predictor + 'a>,
    calibration: Vec<Calibration>,
    /// Per target: the predictor's error paths on calibration trajectories, when the run
    /// samples residuals ([`Sampling::Residual`]) and the target has a motion model.
    residual_banks: Vec<Option<crate::predict::ResidualBank>>,
    /// Realised coverage of the regions, and ACI when [`RunOptions::adaptive`] is set.
    coverage: CoverageMonitor,
}

impl<'a> Forecaster<'a> {
    /// A forecaster with `predictor` and its `calibration` (one per target, shape checked by
    /// the caller); builds the adaptive regions and residual banks `opts` asks for.
    pub fn new(
        scenario: &Scenario,
        predictor: Box<dyn Predictor + 'a>,
        calibration: Vec<Calibration>,
        opts: &RunOptions,
    ) -> Result<Self, OnlineError> {
        let adaptive = match opts.adaptive {
            None => Vec::new(),
            Some(gamma) => {
                if !(gamma > 0.0 && gamma < 1.0) {
                    return Err(OnlineError::AdaptiveStep(gamma));
                }
                let layout = crate::predict::Layout::for_scenario(scenario);
                (0..scenario.targets.len())
                    .map(|m| {
                        // Static targets need no regions; those without a motion model
                        // keep their worst-case ones (there is nothing to calibrate on).
                        if !scenario.targets[m].moves_by_model() {
                            return Ok(None);
                        }
                        crate::predict::eval::score_table(
                            scenario,
                            predictor.as_ref(),
                            m,
                            opts.calibration_size,
                            crate::predict::dataset::DEFAULT_DATA_SEED,
                            &layout.times,
                        )
                        .map(|table| {
                            Some(crate::predict::AdaptiveRegions::new(
                                table,
                                opts.region_rule,
                                scenario.params.delta,
                                gamma,
                            ))
                        })
                    })
                    .collect::<Result<Vec<_>, _>>()?
            }
        };
        let residual_banks = (0..scenario.targets.len())
            .map(|m| {
                (opts.sampling == Sampling::Residual
                    && opts.use_regions
                    && scenario.targets[m].moves_by_model())
                .then(|| {
                    crate::predict::ResidualBank::new(
                        scenario,
                        m,
                        crate::predict::residuals::RESIDUAL_PATHS.min(opts.calibration_size),
                        crate::predict::dataset::DEFAULT_DATA_SEED,
                    )
                })
            })
            .collect();
        Ok(Forecaster {
            predictor,
            calibration,
            residual_banks,
            coverage: CoverageMonitor::new(scenario.targets.len(), adaptive),
        })
    }

    /// The coverage monitor.
    pub(super) fn coverage(&self) -> &CoverageMonitor {
        &self.coverage
    }

    /// Forgets the pending coverage checks of target `m` (its track restarted).
    pub fn forget(&mut self, m: TargetId) {
        self.coverage.forget(m.0);
    }

    /// Checks the coverage of the regions due at step `k` against the book, and every few
    /// seconds remembers the forecasts made now.
    pub fn check_coverage(&mut self, scenario: &Scenario, k: usize, targets: &TargetBook) {
        let dt = scenario.params.dt;
        self.coverage.resolve(k, targets);
        if CoverageMonitor::due(k, dt) {
            let forecasts = self.forecasts(scenario, k, targets);
            self.coverage
                .remember(k, dt, scenario.horizon_steps(), &forecasts, |m| {
                    !scenario.targets[m].is_static() && !targets.history(TargetId(m)).is_empty()
                });
        }
    }

    /// Forecasts of every target at step `k` from the book's histories.
    pub fn forecasts(&self, scenario: &Scenario, k: usize, targets: &TargetBook) -> Vec<Forecast> {
        let horizon = scenario.horizon_steps();
        let dt = scenario.params.dt;
        (0..scenario.targets.len())
            .map(|m| {
                let hist = targets.history(TargetId(m));
                let origin = hist
                    .last()
                    .copied()
                    .unwrap_or_else(|| scenario.targets[m].motion.start());
                let path = self
                    .predictor
                    .predict(m, hist, horizon)
                    .unwrap_or_else(|_| vec![origin; horizon]);
                let radius = if scenario.targets[m].is_static() {
                    vec![0.0; horizon]
                } else if let Some(aci) = self.coverage.adaptive(m) {
                    aci.planning_radii_at(k)
                } else {
                    self.calibration[m].radii_at(k).to_vec()
                };
                // v*: the fastest speed seen so far, and never below the slowest speed the
                // scene's motion model allows (the velocity known at t = 0, V_0 in the paper).
                let prior = scenario.targets[m]
                    .motion
                    .speed_bounds()
                    .map_or(0.0, |b| b.0);
                // The error paths that stay inside this forecast's region (a predictor that
                // fails on its calibration data leaves the target with disc samples).
                let residuals = match &self.residual_banks[m] {
                    Some(bank) => bank
                        .at(self.predictor.as_ref(), k)
                        .map(|paths| {
                            paths
                                .iter()
                                .filter(|p| crate::predict::residuals::inside(p, &radius))
                                .cloned()
                                .collect()
                        })
                        .unwrap_or_default(),
                    None => Vec::new(),
                };
                let heading = crate::predict::residuals::heading(origin, &path);
                Forecast {
                    origin,
                    path,
                    heading,
                    radius,
                    max_speed: recent_top_speed(hist, dt).max(prior),
                    residuals,
                }
            })
            .collect()
    }
}
