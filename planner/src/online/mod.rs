//! The online receding-horizon loop (paper Alg. 2) and the simulated world.
//!
//! [`OnlinePlanner::step`] is one step of the loop and does no I/O: an [`Observation`] in, one
//! [`Command`] per robot and the [`StepEvent`]s out. [`OnlinePlanner::run`] drives it against
//! a [`Link`] (observe, step, report the events in order, dispatch); the simulated world, the
//! LCM and ROS 1 bridges and replay all implement it.
//!
//! Each step: observe; append target positions to their histories; apply robot failures (a
//! subtask in progress loses its group and is rescheduled); release timed tasks and reactive
//! rules whose condition was observed; finish subtasks whose duration elapsed and start those
//! whose whole group is at the target (partial synchronisation), whose predecessors have started
//! and that overlap no exclusive subtask; update η* (−dt per step, eq. (8) on completions);
//! replan on new tasks or failures, or when the current plan's re-evaluation η*_t exceeds
//! (1+γ)η* (adopting the new plan only if it is better); dispatch.
//!
//! The loop's state is a few owned types, each in its own file: [`Context`] (scene, backend,
//! options, map), [`Forecaster`] (predictor, regions, coverage), [`TargetBook`], [`Fleet`],
//! [`PlanInForce`] and [`Releases`]. Its stages live in files of their own: [`link`] (the
//! contract), [`sim_world`], `observe` (ingesting an observation), `replan` (problems, η*_t
//! and searches), `execute` (starting, finishing and commanding), `coverage` (online coverage
//! and ACI) and [`report`].

mod context;
mod coverage;
pub mod decorators;
mod events;
mod execute;
mod fleet;
mod forecaster;
mod ids;
pub mod link;
mod observe;
mod options;
mod plan_in_force;
mod releases;
mod replan;
pub mod report;
pub mod sim_world;
mod targets;

use nalgebra::Point2;

use crate::mcts::SearchResult;
use crate::mission::{Mission, SubtaskStatus};
use crate::predict::{Calibration, Predictor, max_observed_speed_over};
use crate::scene::Scenario;
use gpu_rollouts::Backend;

use crate::batch::{self, PlanningProblem};
pub use context::Context;
pub use decorators::{Interruptible, PaceError, Paced};
pub use events::StepEvent;
pub use fleet::{Fleet, RobotState};
pub use forecaster::Forecaster;
pub use ids::{RobotId, TargetId};
pub use link::{Command, Link, LinkError, Observation, ObservationError, RunEvent};
pub use options::{
    MAX_WORLD_STEPS, OptionError, PlanningFailure, ReplanEvent, ReplanProtocol, ReplanReason,
    RunOptions, Sampling,
};
pub use plan_in_force::{Plan, PlanInForce};
pub use releases::Releases;
pub use report::{ExecutedSubtask, HeldSpan, RunReport, task_average};
pub use sim_world::SimWorld;
pub use targets::{Sighting, TargetBook, TargetTrack};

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
    /// The scene, backend, options and obstacle map.
    ctx: Context<'a>,
    /// The predictor, its regions and their coverage.
    forecaster: Forecaster<'a>,
    /// The mission.
    pub mission: Mission,
    /// What the loop has seen of each target.
    targets: TargetBook,
    /// What the loop knows of each robot.
    fleet: Fleet,
    /// The plan in force and the replanning history.
    plan: PlanInForce,
    /// The tasks and rules released so far.
    releases: Releases,
    /// Events of the step under way, in the order they happened.
    events: Vec<StepEvent>,
}

/// What one [`OnlinePlanner::step`] decided.
#[derive(Debug, Clone)]
pub struct StepOutput {
    /// One command per robot, to dispatch now.
    pub commands: Vec<Command>,
    /// What the step decided or saw, in order (report them before dispatching).
    pub events: Vec<StepEvent>,
    /// Progress after the step.
    pub progress: Progress,
    /// Whether the run is over (the mission is complete with nothing left to release, or
    /// the time is up): [`OnlinePlanner::report`] gives its report.
    pub finished: bool,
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
        let forecaster = Forecaster::new(scenario, predictor, calibration, &opts)?;
        Ok(OnlinePlanner {
            ctx: Context {
                scenario,
                backend,
                map: batch::obstacle_map(scenario),
                opts,
            },
            forecaster,
            mission: Mission::default(),
            targets: TargetBook::new(scenario.targets.len()),
            fleet: Fleet::new(scenario),
            plan: PlanInForce::default(),
            releases: Releases::new(scenario),
            events: Vec::new(),
        })
    }

    /// Runs the whole mission against `link`, calling `progress` once per step: each step
    /// observes, [`steps`](OnlinePlanner::step), reports the step's events in order and
    /// dispatches its commands.
    pub fn run(
        &mut self,
        link: &mut dyn Link,
        progress: &mut dyn FnMut(&Progress),
    ) -> Result<RunReport, OnlineError> {
        let dt = self.ctx.scenario.params.dt;
        let mut k = 0usize;
        loop {
            let t = k as f64 * dt;
            let obs = link.observe(t)?;
            let out = match self.step(t, &obs) {
                Ok(out) => out,
                Err(e) => {
                    // What the failed step saw before it failed is reported all the same.
                    for event in self.take_events() {
                        link.report(&event.as_run_event());
                    }
                    return Err(e);
                }
            };
            for event in &out.events {
                link.report(&event.as_run_event());
            }
            link.dispatch(t, &out.commands)?;
            progress(&out.progress);
            if out.finished {
                return Ok(self.report(t));
            }
            k += 1;
        }
    }

    /// One step of the loop at mission time `time` (step `time / dt`, from 0) on `obs`: takes
    /// the observation in, applies failures, releases tasks, advances execution, replans as
    /// Alg. 2 says (holding the robots on a planning failure with
    /// [`PlanningFailure::Hold`]), starts the subtasks ready and commands every robot. Does
    /// no I/O. On an error, the events the step produced before it stay for
    /// [`OnlinePlanner::take_events`].
    pub fn step(&mut self, time: f64, obs: &Observation) -> Result<StepOutput, OnlineError> {
        let t = time;
        let dt = self.ctx.scenario.params.dt;
        let k = (t / dt).round() as usize;
        self.events.clear();
        obs.check(self.ctx.scenario, t)?;
        let newly_observed = self.ingest(t, obs);
        let mut trigger: Option<ReplanReason> = if k == 0 {
            Some(ReplanReason::Initial)
        } else if newly_observed {
            Some(ReplanReason::Observed)
        } else {
            None
        };
        if self.apply_failures(t, obs) {
            trigger = Some(ReplanReason::RobotFailure);
        }
        if self.release(t, obs)? && k > 0 {
            trigger = Some(ReplanReason::NewTask);
        }
        let completed = self.advance_execution(t);
        self.update_eta(&completed, dt, k);
        if k > 0 && self.ctx.opts.periodic.is_some() {
            // P10: new tasks and failures wait for the next periodic replanning.
            trigger = None;
        }
        if self.plan.holding().is_some() {
            // Held after a planning failure: try again every step.
            trigger = Some(ReplanReason::Recovery);
        }
        self.report_awaited(t);
        let planned = match trigger {
            Some(reason) => self.replan(t, k, reason, true),
            None => self.maybe_replan(t, k),
        };
        match planned {
            Ok(()) => {
                if let Some(held_for) = self.plan.resume(t) {
                    self.events.push(StepEvent::Resumed { time: t, held_for });
                }
            }
            Err(e) => match self.ctx.opts.on_planning_failure {
                PlanningFailure::Stop => return Err(e),
                PlanningFailure::Hold => self.hold(t, e.to_string()),
            },
        }
        self.start_ready(t);
        let commands = self.commands(t);
        let progress = Progress {
            time: t,
            done: self
                .mission
                .subtasks
                .iter()
                .filter(|s| matches!(s.status, SubtaskStatus::Done { .. }))
                .count(),
            total: self.mission.subtasks.len(),
            eta: self.plan.eta_star,
            holding: self.plan.holding().map(str::to_string),
        };
        let releases_left = self.releases.pending(self.ctx.scenario, t);
        let done = self.mission.complete() && !releases_left && !self.ctx.opts.keep_running;
        Ok(StepOutput {
            commands,
            events: self.take_events(),
            progress,
            finished: done || t >= self.ctx.opts.max_time,
        })
    }

    /// Takes the events produced since the last step began (those of a step that failed).
    pub fn take_events(&mut self) -> Vec<StepEvent> {
        std::mem::take(&mut self.events)
    }

    /// Reports every pending event to `link`, in order.
    fn report_events(&mut self, link: &mut dyn Link) {
        for event in self.take_events() {
            link.report(&event.as_run_event());
        }
    }

    /// Observes t = 0, releases the static tasks and runs one search: the initial plan.
    pub fn initial_search(
        &mut self,
        link: &mut dyn Link,
    ) -> Result<(PlanningProblem, SearchResult), OnlineError> {
        let pp = self.initial_problem(link)?;
        let result = crate::baselines::search(
            self.ctx.opts.search,
            &pp.problem,
            &pp.vstar,
            self.ctx.backend,
            &self.ctx.opts.mcts,
        )?;
        Ok((pp, result))
    }

    /// Observes t = 0, releases the static tasks and builds the flat problem of the first search.
    pub fn initial_problem(&mut self, link: &mut dyn Link) -> Result<PlanningProblem, OnlineError> {
        let obs = link.observe(0.0)?;
        obs.check(self.ctx.scenario, 0.0)?;
        self.events.clear();
        self.ingest(0.0, &obs);
        let released = self.release(0.0, &obs);
        self.report_events(link);
        released?;
        let forecasts = self.forecasts(0);
        self.build(0.0, &forecasts)
    }

    /// Plans once at t = 0 in the scene's simulated world (`umbrella plan`).
    pub fn initial_plan(&mut self) -> Result<crate::plan::InitialPlan, OnlineError> {
        let scenario = self.ctx.scenario;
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
    fn hold(&mut self, t: f64, reason: String) {
        let unseen: Vec<&str> = (0..self.fleet.len())
            .filter(|&n| self.fleet.alive(RobotId(n)) && !self.fleet.seen(RobotId(n)))
            .map(|n| self.ctx.scenario.robots[n].name.as_str())
            .collect();
        let reason = if unseen.is_empty() {
            reason
        } else {
            format!("{reason}; robots not observed yet: {}", unseen.join(", "))
        };
        if self.plan.hold(t, reason.clone()) {
            self.events.push(StepEvent::Holding { time: t, reason });
        }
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
