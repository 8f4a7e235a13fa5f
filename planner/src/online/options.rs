//! Options of an online run and the vocabulary of its replanning decisions.

use std::time::Duration;

use crate::mcts::MctsParams;
use crate::predict::RegionRule;
use crate::scene::Scenario;

/// Why a replanning happened.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum ReplanReason {
    /// The initial plan at t = 0.
    Initial,
    /// New tasks were released.
    NewTask,
    /// A robot failed.
    RobotFailure,
    /// η*_t exceeded (1+γ)η*.
    Degradation,
    /// Periodic replanning (the P10 baseline).
    Periodic,
    /// A robot or target was observed for the first time (or again after a jump), so work
    /// that waited for it can be planned.
    Observed,
    /// Planning succeeded again after a failure held the robots.
    Recovery,
}

/// When the loop replans, besides its first plan.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ReplanProtocol {
    /// Alg. 2: on environmental changes (new tasks, robot failures, first sightings) and when
    /// the current plan's metric degrades, η*_t > (1 + γ)·η*.
    #[default]
    Full,
    /// Only on environmental changes: how the paper's static baselines "simply replan when
    /// environmental changes occur" (the default for NTP, MILP and BnB in comparisons).
    EventOnly,
}

named_variants!(ReplanProtocol {
    Full => "full",
    EventOnly => "event-only",
});

/// How Eval's sampled worlds deviate from a target's forecast.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Sampling {
    /// One offset per sample and target, uniform in the unit disc and scaled by the CP radius
    /// at every step: a rigid shift of the forecast (the model before 2026-12, and what
    /// recordings made before the option replay with).
    #[default]
    Disc,
    /// The predictor's own error paths on calibration trajectories that stayed inside the
    /// region ([`crate::predict::residuals`]): samples err as the predictor does, mostly
    /// along track. Targets without calibration data (static, no motion model) keep discs.
    Residual,
}

named_variants!(Sampling {
    Disc => "disc",
    Residual => "residual",
});

/// What the loop does when planning fails (an infeasible moment, a backend error).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PlanningFailure {
    /// End the run with the error (simulated runs and experiments: a scene that cannot be
    /// planned is worth a clear error).
    #[default]
    Stop,
    /// Hold the robots that are not performing a subtask, report [`RunEvent::Holding`] and
    /// retry every step; resume when planning succeeds (live bridges).
    Hold,
}

/// One replanning event.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ReplanEvent {
    /// Mission time, s.
    pub time: f64,
    /// Why.
    pub reason: ReplanReason,
    /// Whether the new plan was adopted.
    pub adopted: bool,
    /// Tree nodes explored.
    pub nodes: usize,
    /// η of the new plan.
    pub eta_new: f64,
    /// Mean sampled average makespan of the new plan, s.
    pub mean_new: f64,
    /// η*_t of the current plan before replanning (∞ when there was none).
    pub eta_current: f64,
    /// Mean sampled average makespan of the current plan before replanning (∞ when none).
    pub mean_current: f64,
    /// Pending subtasks at that time.
    pub pending: usize,
    /// Search wall time, s.
    pub search_s: f64,
}

/// Options of an online run, fully resolved (recordings store them so that a replay rebuilds
/// the run without the command line that made it).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RunOptions {
    /// Search parameters (budget, iterations, Q, seed…).
    pub mcts: MctsParams,
    /// Stop after this mission time, s.
    pub max_time: f64,
    /// Region rule for conformal radii.
    pub region_rule: RegionRule,
    /// Calibration trajectories per target.
    pub calibration_size: usize,
    /// Use CP regions in Eval (false: the NU baseline).
    pub use_regions: bool,
    /// Optimise the weighted makespan with task priorities.
    pub weighted: bool,
    /// Replan every this many seconds instead of event-triggered (P10 baseline), if set: new
    /// tasks and robot failures are planned for at the next period, not when they happen.
    pub periodic: Option<f64>,
    /// The assignment search (CP-MCTS, or a baseline's).
    pub search: crate::baselines::SearchMethod,
    /// Adaptive conformal inference with this step γ (see [`crate::predict::adaptive`]): each
    /// moving target's failure level follows its realised joint coverage during the run. None:
    /// fixed regions at the scene's δ.
    pub adaptive: Option<f64>,
    /// What to do when planning fails.
    pub on_planning_failure: PlanningFailure,
    /// Keep stepping after the mission is done (waiting for tasks submitted at run time)
    /// until `max_time`; otherwise the run ends when every task is done.
    pub keep_running: bool,
    /// Whether the degradation trigger runs (Alg. 2) or only events replan.
    pub protocol: ReplanProtocol,
    /// How robots reach moving targets in the sampled worlds of Eval, and how the simulated
    /// worlds of `run` and the experiments move them (one model for both; pursuit by default).
    pub execution: gpu_rollouts::Execution,
    /// How the sampled worlds of Eval deviate from the forecast (recordings made before this
    /// option replay with discs, as they ran).
    #[serde(default)]
    pub sampling: Sampling,
    /// What the makespan averages over: subtasks or tasks (the paper's T̄); recordings made
    /// before this option replay with subtasks, as they ran.
    #[serde(default)]
    pub objective: crate::batch::Objective,
    /// How the search's rollouts pick the next subtask; recordings made before this option
    /// replay with the uniform order, as they ran.
    #[serde(default)]
    pub rollout: gpu_rollouts::RolloutOrder,
}

/// The most time steps a simulated world may hold ([`RunOptions::world_steps`]): it stores
/// every step of every target, and a bound keeps a mistyped `--max-time 1e30` from allocating
/// a giant one. Live bridges store no world and have no such bound.
pub const MAX_WORLD_STEPS: f64 = 1e6;

/// An option of [`RunOptions`] out of its range; `option` is the field's name (the CLI's flag
/// without the leading dashes, with `-` for `_`).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{option} {value}: {expected}")]
pub struct OptionError {
    /// The option, e.g. `max-time`.
    pub option: &'static str,
    /// The value given, as written.
    pub value: String,
    /// What the option takes.
    pub expected: String,
}

impl RunOptions {
    /// Checks every time and count of the options against its range: the mission time is
    /// finite and positive, the replanning period finite and positive, the ACI step in (0, 1),
    /// at least one calibration trajectory, a finite exploration constant and a non-zero leaf
    /// batch. Every constructor of the online planner calls it.
    pub fn validate(&self) -> Result<(), OptionError> {
        let bad = |option: &'static str, value: f64, expected: String| OptionError {
            option,
            value: value.to_string(),
            expected,
        };
        if !(self.max_time > 0.0 && self.max_time.is_finite()) {
            return Err(bad(
                "max-time",
                self.max_time,
                "expected a finite, positive mission time in seconds".into(),
            ));
        }
        if let Some(period) = self.periodic
            && !(period > 0.0 && period.is_finite())
        {
            return Err(bad(
                "periodic",
                period,
                "expected a finite, positive period in seconds".into(),
            ));
        }
        if let Some(gamma) = self.adaptive
            && !(gamma > 0.0 && gamma < 1.0)
        {
            return Err(bad(
                "adaptive-cp",
                gamma,
                "the step γ must lie in (0, 1)".into(),
            ));
        }
        if self.calibration_size == 0 {
            return Err(OptionError {
                option: "calibration-size",
                value: "0".into(),
                expected: "expected at least one calibration trajectory".into(),
            });
        }
        if !(self.mcts.exploration >= 0.0 && self.mcts.exploration.is_finite()) {
            return Err(bad(
                "exploration",
                self.mcts.exploration,
                "expected a finite, non-negative exploration constant".into(),
            ));
        }
        if self.mcts.leaf_batch == Some(0) {
            return Err(OptionError {
                option: "leaf-batch",
                value: "0".into(),
                expected: "expected at least one leaf per batch".into(),
            });
        }
        Ok(())
    }

    /// The steps a simulated world needs for this run on a scene with time step `dt` and a
    /// prediction horizon of `horizon` steps: the mission's, the horizon's and two more. At
    /// most [`MAX_WORLD_STEPS`] for the mission.
    pub fn world_steps(&self, dt: f64, horizon: usize) -> Result<usize, OptionError> {
        self.validate()?;
        let steps = self.max_time / dt;
        if !(steps <= MAX_WORLD_STEPS) {
            return Err(OptionError {
                option: "max-time",
                value: self.max_time.to_string(),
                expected: format!(
                    "a simulated world holds at most {} s ({MAX_WORLD_STEPS} steps of {dt} s)",
                    MAX_WORLD_STEPS * dt
                ),
            });
        }
        Ok(steps as usize + horizon + 2)
    }

    /// Paper defaults for `scenario`.
    pub fn for_scenario(scenario: &Scenario) -> RunOptions {
        let p = &scenario.params;
        RunOptions {
            mcts: MctsParams {
                budget: Duration::from_secs_f64(p.budget),
                max_iterations: None,
                exploration: p.exploration,
                zeta_filter: true,
                extra_rollouts: 0,
                seed: p.seed,
                leaf_batch: None,
                transpositions: true,
                overlap: true,
                polish: true,
                polish_exchanges: true,
                polish_share: MctsParams::default().polish_share,
                polish_kicks: true,
                fill_batches: MctsParams::default().fill_batches,
            },
            max_time: 1000.0,
            region_rule: RegionRule::Normalized,
            calibration_size: 1000,
            use_regions: true,
            weighted: false,
            periodic: None,
            search: crate::baselines::SearchMethod::CpMcts,
            adaptive: None,
            on_planning_failure: PlanningFailure::Stop,
            keep_running: false,
            protocol: ReplanProtocol::Full,
            execution: gpu_rollouts::Execution::Pursuit,
            sampling: Sampling::Residual,
            objective: crate::batch::Objective::Subtasks,
            rollout: gpu_rollouts::RolloutOrder::Earliest,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_time_and_count_is_checked_against_its_range() {
        let scenario = Scenario::load("lab").expect("the lab scene");
        let (dt, horizon) = (scenario.params.dt, scenario.horizon_steps());
        let good = RunOptions::for_scenario(&scenario);
        assert_eq!(good.validate(), Ok(()));
        for max_time in [f64::INFINITY, f64::NAN, -1.0, 0.0] {
            let o = RunOptions {
                max_time,
                ..good.clone()
            };
            let e = o.validate().unwrap_err();
            assert_eq!(e.option, "max-time", "{max_time}");
            assert!(e.to_string().starts_with("max-time "), "{e}");
            assert_eq!(o.world_steps(dt, horizon), Err(e));
        }
        // A simulated world is bounded; the longest one allowed is allowed.
        let huge = RunOptions {
            max_time: 1e30,
            ..good.clone()
        };
        assert_eq!(huge.validate(), Ok(()), "a live bridge may run that long");
        let e = huge.world_steps(dt, horizon).unwrap_err();
        assert!(e.to_string().contains("at most"), "{e}");
        let longest = RunOptions {
            max_time: MAX_WORLD_STEPS * dt,
            ..good.clone()
        };
        assert_eq!(
            longest.world_steps(dt, horizon),
            Ok(MAX_WORLD_STEPS as usize + horizon + 2)
        );
        let o = RunOptions {
            periodic: Some(f64::NAN),
            ..good.clone()
        };
        assert_eq!(o.validate().unwrap_err().option, "periodic");
        let o = RunOptions {
            adaptive: Some(1.0),
            ..good.clone()
        };
        assert_eq!(o.validate().unwrap_err().option, "adaptive-cp");
        let o = RunOptions {
            calibration_size: 0,
            ..good.clone()
        };
        assert_eq!(o.validate().unwrap_err().option, "calibration-size");
        let mut o = good.clone();
        o.mcts.exploration = f64::INFINITY;
        assert_eq!(o.validate().unwrap_err().option, "exploration");
        let mut o = good;
        o.mcts.leaf_batch = Some(0);
        assert_eq!(o.validate().unwrap_err().option, "leaf-batch");
    }
}
