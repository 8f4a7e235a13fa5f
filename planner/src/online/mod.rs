//! The online receding-horizon loop (paper Alg. 2) and the simulated world.
//!
//! The loop talks to the outside world only through [`Link`]: it dispatches one [`Command`] per
//! robot and receives an [`Observation`] per step. The simulated world, the LCM and ROS 1
//! bridges and replay all implement it.
//!
//! Each step: observe; append target positions to their histories; apply robot failures (a
//! subtask in progress loses its group and is rescheduled); release timed tasks and reactive
//! rules whose condition was observed; finish subtasks whose duration elapsed and start those
//! whose whole group is at the target (partial synchronisation), whose predecessors have started
//! and that overlap no exclusive subtask; update η* (−dt per step, eq. (8) on completions);
//! replan on new tasks or failures, or when the current plan's re-evaluation η*_t exceeds
//! (1+γ)η* (adopting the new plan only if it is better); dispatch.
//!
//! The loop's stages live in files of their own: [`link`] (the contract), [`sim_world`],
//! `observe` (ingesting an observation), `replan` (problems, η*_t and searches), `execute`
//! (starting, finishing and commanding), `coverage` (online coverage and ACI) and [`report`].

mod coverage;
pub mod decorators;
mod execute;
pub mod link;
mod observe;
mod options;
mod replan;
pub mod report;
pub mod sim_world;

use nalgebra::Point2;

use crate::mcts::SearchResult;
use crate::mission::{Mission, SubtaskStatus};
use crate::predict::{Calibration, Predictor, max_observed_speed_over};
use crate::scene::Scenario;
use gpu_rollouts::{Backend, ObstacleMap};

use crate::batch::{self, PlanningProblem};
use coverage::CoverageMonitor;
pub use decorators::{Interruptible, PaceError, Paced};
pub use link::{Command, Link, LinkError, Observation, ObservationError, RunEvent};
pub use options::{
    MAX_WORLD_STEPS, OptionError, PlanningFailure, ReplanEvent, ReplanProtocol, ReplanReason,
    RunOptions, Sampling,
};
pub use report::{ExecutedSubtask, HeldSpan, RunReport, task_average};
pub use sim_world::SimWorld;

/// Why the online loop, or building its planner, failed.
#[derive(Debug, thiserror::Error)]
pub enum OnlineError {
    /// The predictor could not be chosen, loaded or calibrated.
    #[error("predictor: {0}")]
    Predictor(#[from] crate::predict::PredictError),
    /// A precomputed calibration does not fit the scene.
    #[error("calibration: expected {targets} targets with {horizon}-step radii")]
    CalibrationShape {
        /// Targets in the scene.
        targets: usize,
        /// The scene's prediction horizon, steps.
        horizon: usize,
    },
    /// The ACI step is out of range.
    #[error("adaptive regions: the step γ must lie in (0, 1), got {0}")]
    AdaptiveStep(f64),
    /// An option is out of its range ([`RunOptions::validate`]).
    #[error(transparent)]
    Option(#[from] OptionError),
    /// The planning problem could not be built (e.g. a subtask no capable team can reach).
    #[error(transparent)]
    Problem(#[from] crate::batch::PlanError),
    /// The rollout backend failed while evaluating the current plan.
    #[error(transparent)]
    Backend(#[from] gpu_rollouts::BackendError),
    /// The search failed.
    #[error(transparent)]
    Search(#[from] crate::mcts::SearchError),
    /// A scene task's formula could not be released into the mission.
    #[error(transparent)]
    Task(#[from] crate::mission::TaskError),
    /// The link failed (transport, Ctrl-C).
    #[error(transparent)]
    Link(#[from] LinkError),
    /// An observation does not fit the scene.
    #[error(transparent)]
    Observation(#[from] ObservationError),
}

/// The online planner state.
pub struct OnlinePlanner<'a> {
    scenario: &'a Scenario,
    backend: &'a dyn Backend,
    predictor: Box<dyn Predictor + 'a>,
    calibration: Vec<Calibration>,
    /// Per target: the predictor's error paths on calibration trajectories, when the run
    /// samples residuals ([`Sampling::Residual`]) and the target has a motion model.
    residual_banks: Vec<Option<crate::predict::ResidualBank>>,
    opts: RunOptions,
    map: ObstacleMap,
    /// The mission.
    pub mission: Mission,
    /// Current plan: ordered (mission subtask, robots with actions).
    plan: Vec<(usize, Vec<(usize, String)>)>,
    /// η* of the current plan over every subtask not done (those in progress as fixed terms;
    /// see [`OnlinePlanner::whole_plan_value`]).
    eta_star: f64,
    /// Seed of the sample offsets of the current plan's problem: the plan is re-evaluated on
    /// the same offsets for its whole life (common random numbers), so η*_t moves only when
    /// the forecasts or the execution do.
    plan_seed: Option<u64>,
    /// Per target: one position per step since its first real observation (or its last jump);
    /// empty while a moving target has not been seen.
    histories: Vec<Vec<Point2<f64>>>,
    /// Per target: the step of `histories[m][0]`.
    history_origin: Vec<usize>,
    /// Per target: the step and position of its last real observation.
    last_seen: Vec<Option<(usize, Point2<f64>)>>,
    /// Per target: whether waiting on it was reported.
    awaited: Vec<bool>,
    /// Per target: every known position per step, for the report's plots.
    target_tracks: Vec<Vec<Point2<f64>>>,
    robot_pos: Vec<Point2<f64>>,
    /// Per robot: whether a position was ever observed (unseen robots get no work).
    robot_seen: Vec<bool>,
    /// Since when, and why, planning has failed and the robots are held.
    holding: Option<(f64, String)>,
    /// The holds that ended (for the report).
    held: Vec<report::HeldSpan>,
    alive: Vec<bool>,
    released_tasks: Vec<bool>,
    fired_rules: Vec<bool>,
    observed: std::collections::BTreeSet<String>,
    replans: Vec<ReplanEvent>,
    failures: Vec<(String, f64)>,
    /// Realised coverage of the regions, and ACI when [`RunOptions::adaptive`] is set.
    coverage: CoverageMonitor,
    robot_tracks: Vec<Vec<Point2<f64>>>,
    last_periodic: f64,
    search_counter: u64,
}

/// Per-step progress for displays.
#[derive(Debug, Clone)]
pub struct Progress {
    /// Mission time.
    pub time: f64,
    /// Subtasks done.
    pub done: usize,
    /// Subtasks released.
    pub total: usize,
    /// Current η*.
    pub eta: f64,
    /// Why the robots are held, while planning fails ([`PlanningFailure::Hold`]).
    pub holding: Option<String>,
}

impl<'a> OnlinePlanner<'a> {
    /// A planner with the scene's default predictor: the shipped LSTM with its stored radii
    /// when weights for the scene are shipped (and the stored calibration matches the rule,
    /// δ and calibration size), else constant velocity calibrated at start-up.
    pub fn new(
        scenario: &'a Scenario,
        backend: &'a dyn Backend,
        opts: RunOptions,
    ) -> Result<Self, OnlineError> {
        let selected = crate::predict::shipped::select(scenario, None, None)?;
        OnlinePlanner::with_selected(scenario, backend, selected, opts)
    }

    /// A planner with a chosen predictor (see [`crate::predict::shipped::select`]): its stored
    /// calibration when it matches `opts`, else one computed now.
    pub fn with_selected(
        scenario: &'a Scenario,
        backend: &'a dyn Backend,
        selected: crate::predict::shipped::Selected,
        opts: RunOptions,
    ) -> Result<Self, OnlineError> {
        match selected.calibration_for(
            opts.region_rule,
            scenario.params.delta,
            opts.calibration_size,
        ) {
            Some(cal) => {
                OnlinePlanner::with_calibration(scenario, backend, selected.predictor, cal, opts)
            }
            None => OnlinePlanner::with_predictor(scenario, backend, selected.predictor, opts),
        }
    }

    /// A planner with a given predictor, calibrated now (a planner without regions, the NU
    /// and static baselines, needs no calibration: its radii are zero, and so is the coverage
    /// it reports).
    pub fn with_predictor(
        scenario: &'a Scenario,
        backend: &'a dyn Backend,
        predictor: Box<dyn Predictor + 'a>,
        opts: RunOptions,
    ) -> Result<Self, OnlineError> {
        opts.validate()?;
        let horizon = scenario.horizon_steps();
        if !opts.use_regions && opts.adaptive.is_none() {
            let layout = crate::predict::Layout::for_scenario(scenario);
            let zero = (0..scenario.targets.len())
                .map(|_| {
                    Calibration::zero(
                        opts.region_rule,
                        scenario.params.delta,
                        horizon,
                        layout.times.clone(),
                    )
                })
                .collect();
            return OnlinePlanner::with_calibration(scenario, backend, predictor, zero, opts);
        }
        let calibration = crate::predict::calibrate_scene(
            scenario,
            predictor.as_ref(),
            opts.region_rule,
            opts.calibration_size,
            horizon,
        )?;
        OnlinePlanner::with_calibration(scenario, backend, predictor, calibration, opts)
    }

    /// A planner with a given predictor and a precomputed calibration (one per target).
    pub fn with_calibration(
        scenario: &'a Scenario,
        backend: &'a dyn Backend,
        predictor: Box<dyn Predictor + 'a>,
        calibration: Vec<Calibration>,
        opts: RunOptions,
    ) -> Result<Self, OnlineError> {
        opts.validate()?;
        let horizon = scenario.horizon_steps();
        if calibration.len() != scenario.targets.len()
            || calibration
                .iter()
                .any(|c| c.horizon != horizon || c.radii.iter().any(|r| r.len() != horizon))
        {
            return Err(OnlineError::CalibrationShape {
                targets: scenario.targets.len(),
                horizon,
            });
        }
        let n = scenario.robots.len();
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
        Ok(OnlinePlanner {
            scenario,
            backend,
            predictor,
            calibration,
            residual_banks,
            map: batch::obstacle_map(scenario),
            mission: Mission::default(),
            plan: Vec::new(),
            eta_star: f64::INFINITY,
            plan_seed: None,
            histories: vec![Vec::new(); scenario.targets.len()],
            history_origin: vec![0; scenario.targets.len()],
            last_seen: vec![None; scenario.targets.len()],
            awaited: vec![false; scenario.targets.len()],
            target_tracks: vec![Vec::new(); scenario.targets.len()],
            robot_pos: scenario.robots.iter().map(|r| r.initial).collect(),
            robot_seen: vec![false; n],
            holding: None,
            held: Vec::new(),
            alive: vec![true; n],
            released_tasks: vec![false; scenario.tasks.len()],
            fired_rules: vec![false; scenario.rules.len()],
            observed: Default::default(),
            replans: Vec::new(),
            failures: Vec::new(),
            coverage: CoverageMonitor::new(scenario.targets.len(), adaptive),
            robot_tracks: vec![Vec::new(); n],
            last_periodic: 0.0,
            search_counter: 0,
            opts,
        })
    }

    /// Runs the whole mission against `link`, calling `progress` once per step.
    pub fn run(
        &mut self,
        link: &mut dyn Link,
        progress: &mut dyn FnMut(&Progress),
    ) -> Result<RunReport, OnlineError> {
        let dt = self.scenario.params.dt;
        let mut k = 0usize;
        loop {
            let t = k as f64 * dt;
            let obs = link.observe(t)?;
            obs.check(self.scenario, t)?;
            let newly_observed = self.ingest(t, &obs, link);
            let mut trigger: Option<ReplanReason> = if k == 0 {
                Some(ReplanReason::Initial)
            } else if newly_observed {
                Some(ReplanReason::Observed)
            } else {
                None
            };
            if self.apply_failures(t, &obs, link) {
                trigger = Some(ReplanReason::RobotFailure);
            }
            if self.release(t, &obs, link)? && k > 0 {
                trigger = Some(ReplanReason::NewTask);
            }
            let completed = self.advance_execution(t, link);
            self.update_eta(&completed, dt, k);
            if k > 0 && self.opts.periodic.is_some() {
                // P10: new tasks and failures wait for the next periodic replanning.
                trigger = None;
            }
            if self.holding.is_some() {
                // Held after a planning failure: try again every step.
                trigger = Some(ReplanReason::Recovery);
            }
            self.report_awaited(t, link);
            let planned = match trigger {
                Some(reason) => self.replan(t, k, reason, true, link),
                None => self.maybe_replan(t, k, link),
            };
            match planned {
                Ok(()) => {
                    if let Some((since, reason)) = self.holding.take() {
                        link.report(&RunEvent::Resumed {
                            time: t,
                            held_for: t - since,
                        });
                        self.held.push(report::HeldSpan {
                            from: since,
                            seconds: t - since,
                            reason,
                        });
                    }
                }
                Err(e) => match self.opts.on_planning_failure {
                    PlanningFailure::Stop => return Err(e),
                    PlanningFailure::Hold => self.hold(t, e.to_string(), link),
                },
            }
            self.start_ready(t, link);
            let commands = self.commands(t);
            link.dispatch(t, &commands)?;
            progress(&Progress {
                time: t,
                done: self
                    .mission
                    .subtasks
                    .iter()
                    .filter(|s| matches!(s.status, SubtaskStatus::Done { .. }))
                    .count(),
                total: self.mission.subtasks.len(),
                eta: self.eta_star,
                holding: self.holding.as_ref().map(|(_, why)| why.clone()),
            });
            let releases_left = self.released_tasks.iter().any(|r| !r)
                || self.scenario.events.iter().any(|e| e.at > t);
            let done = self.mission.complete() && !releases_left && !self.opts.keep_running;
            if done || t >= self.opts.max_time {
                return Ok(self.report(t));
            }
            k += 1;
        }
    }

    /// Observes t = 0, releases the static tasks and runs one search: the initial plan.
    pub fn initial_search(
        &mut self,
        link: &mut dyn Link,
    ) -> Result<(PlanningProblem, SearchResult), OnlineError> {
        let pp = self.initial_problem(link)?;
        let result = crate::baselines::search(
            self.opts.search,
            &pp.problem,
            &pp.vstar,
            self.backend,
            &self.opts.mcts,
        )?;
        Ok((pp, result))
    }

    /// Observes t = 0, releases the static tasks and builds the flat problem of the first search.
    pub fn initial_problem(&mut self, link: &mut dyn Link) -> Result<PlanningProblem, OnlineError> {
        let obs = link.observe(0.0)?;
        obs.check(self.scenario, 0.0)?;
        self.ingest(0.0, &obs, link);
        self.release(0.0, &obs, link)?;
        let forecasts = self.forecasts(0);
        self.build(0.0, &forecasts)
    }

    /// Plans once at t = 0 in the scene's simulated world (`umbrella plan`).
    pub fn initial_plan(&mut self) -> Result<crate::plan::InitialPlan, OnlineError> {
        let scenario = self.scenario;
        let mut world = SimWorld::new(
            scenario,
            scenario.params.seed,
            scenario.horizon_steps() + 1,
            Vec::new(),
        );
        let (pp, result) = self.initial_search(&mut world)?;
        Ok(crate::plan::InitialPlan::from_search(
            scenario,
            &pp,
            &result,
            &self.mission,
        ))
    }

    /// Drops the plan and holds the robots after a planning failure; reports why when holding
    /// starts or its reason changes.
    fn hold(&mut self, t: f64, reason: String, link: &mut dyn Link) {
        let unseen: Vec<&str> = (0..self.scenario.robots.len())
            .filter(|&n| self.alive[n] && !self.robot_seen[n])
            .map(|n| self.scenario.robots[n].name.as_str())
            .collect();
        let reason = if unseen.is_empty() {
            reason
        } else {
            format!("{reason}; robots not observed yet: {}", unseen.join(", "))
        };
        self.plan.clear();
        self.eta_star = f64::INFINITY;
        let changed = self.holding.as_ref().is_none_or(|(_, why)| *why != reason);
        if changed {
            link.report(&RunEvent::Holding {
                time: t,
                reason: &reason,
            });
        }
        let since = self.holding.as_ref().map_or(t, |(since, _)| *since);
        self.holding = Some((since, reason));
    }
}

/// v*, the target speed ζ compares robots with, looks this far back, s: a burst of speed (or
/// of mocap noise) makes targets uncatchable for a while, not for the rest of the run.
pub const TOP_SPEED_WINDOW: f64 = 60.0;
/// …and measures speeds over this baseline, s (at least one step), so that a one-step bump
/// of noise counts a fraction of itself.
pub const TOP_SPEED_BASELINE: f64 = 1.0;

/// The fastest speed in the last [`TOP_SPEED_WINDOW`] seconds of `history` (sampled at `dt`),
/// measured over [`TOP_SPEED_BASELINE`].
pub fn recent_top_speed(history: &[Point2<f64>], dt: f64) -> f64 {
    let baseline = ((TOP_SPEED_BASELINE / dt).round() as usize).max(1);
    let window = ((TOP_SPEED_WINDOW / dt).round() as usize).max(1) + baseline;
    let recent = &history[history.len().saturating_sub(window + 1)..];
    max_observed_speed_over(recent, dt, baseline)
}
