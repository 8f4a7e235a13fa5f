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

use std::time::Duration;

use nalgebra::Point2;

use crate::batch::{self, BuildOptions, PlanningProblem, RobotSnapshot};
use crate::mcts::{MctsParams, SearchResult};
use crate::mission::{Mission, SubtaskStatus};
use crate::predict::{Calibration, Forecast, Predictor, RegionRule, max_observed_speed_over};
use crate::scene::{Mobility, Scenario};
use gpu_rollouts::{Assignment, Backend, ObstacleMap, PlanRequest};

/// What a robot is told to do now.
#[derive(Debug, Clone, PartialEq)]
pub enum Command {
    /// Nothing to do: hold position.
    Idle,
    /// Go to target `target` for subtask `subtask`.
    GoTo {
        /// Target index.
        target: usize,
        /// Mission subtask index.
        subtask: usize,
    },
    /// At the target: wait for the rest of the group (stay with the target).
    Wait {
        /// Target index.
        target: usize,
        /// Mission subtask index.
        subtask: usize,
    },
    /// Perform `action` on `target` (stay with the target).
    Perform {
        /// Target index.
        target: usize,
        /// Mission subtask index.
        subtask: usize,
        /// The robot's action in the collaboration.
        action: String,
    },
}

impl Command {
    /// The target the robot should be at, if any.
    pub fn target(&self) -> Option<usize> {
        match self {
            Command::Idle => None,
            Command::GoTo { target, .. }
            | Command::Wait { target, .. }
            | Command::Perform { target, .. } => Some(*target),
        }
    }
}

/// One step of observations.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Observation {
    /// Robot positions (None: no fresh data, the robot is held).
    pub robots: Vec<Option<Point2<f64>>>,
    /// Target positions (None: no fresh data; the last one is repeated).
    pub targets: Vec<Option<Point2<f64>>>,
    /// Observation propositions that hold now (e.g. `poacher`).
    pub events: Vec<String>,
    /// Robots that failed at this step.
    pub failures: Vec<usize>,
    /// Tasks submitted at run time: (name, formula, priority).
    pub submissions: Vec<(String, String, f64)>,
    /// Names of released tasks cancelled now: their pending subtasks are dropped from the plan
    /// (subtasks in progress finish), and the mission no longer waits for them.
    pub cancellations: Vec<String>,
}

/// An observation that does not fit the scene (a link's bug or a malformed recording).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ObservationError {
    /// Not one position slot per robot or per target.
    #[error(
        "observation at t = {time} s has {got} {what} slots, but scene `{scene}` has {want} {what}s"
    )]
    Count {
        /// Mission time.
        time: f64,
        /// `robot` or `target`.
        what: &'static str,
        /// Slots in the observation.
        got: usize,
        /// Robots or targets in the scene.
        want: usize,
        /// Scene name.
        scene: String,
    },
    /// A position with a NaN or infinite coordinate.
    #[error("observation at t = {time} s: {what} `{name}` has a non-finite position ({x}, {y})")]
    NonFinite {
        /// Mission time.
        time: f64,
        /// `robot` or `target`.
        what: &'static str,
        /// Its scene name.
        name: String,
        /// x coordinate.
        x: f64,
        /// y coordinate.
        y: f64,
    },
    /// A robot failure naming no robot of the scene.
    #[error(
        "observation at t = {time} s: robot failure {index} names no robot (scene `{scene}` has {count})"
    )]
    FailureIndex {
        /// Mission time.
        time: f64,
        /// The index given.
        index: usize,
        /// Robots in the scene.
        count: usize,
        /// Scene name.
        scene: String,
    },
}

impl Observation {
    /// Checks that the observation at `time` fits `scenario`: one slot per robot and per
    /// target, finite positions, failures naming robots of the scene.
    pub fn check(&self, scenario: &Scenario, time: f64) -> Result<(), ObservationError> {
        let count = |what, got, want| ObservationError::Count {
            time,
            what,
            got,
            want,
            scene: scenario.name.clone(),
        };
        if self.robots.len() != scenario.robots.len() {
            return Err(count("robot", self.robots.len(), scenario.robots.len()));
        }
        if self.targets.len() != scenario.targets.len() {
            return Err(count("target", self.targets.len(), scenario.targets.len()));
        }
        let names = scenario
            .robots
            .iter()
            .map(|r| ("robot", &r.name))
            .chain(scenario.targets.iter().map(|t| ("target", &t.name)));
        for ((what, name), p) in names.zip(self.robots.iter().chain(&self.targets)) {
            if let Some(p) = p
                && !(p.x.is_finite() && p.y.is_finite())
            {
                return Err(ObservationError::NonFinite {
                    time,
                    what,
                    name: name.clone(),
                    x: p.x,
                    y: p.y,
                });
            }
        }
        if let Some(&index) = self.failures.iter().find(|&&n| n >= scenario.robots.len()) {
            return Err(ObservationError::FailureIndex {
                time,
                index,
                count: scenario.robots.len(),
                scene: scenario.name.clone(),
            });
        }
        Ok(())
    }
}

/// A link failure.
#[derive(Debug, thiserror::Error)]
#[error("link: {0}")]
pub struct LinkError(pub String);

/// Something the loop decided or saw, reported to the link (bridges publish it, recorders
/// write it, replay compares it).
#[derive(Debug, Clone, Copy)]
pub enum RunEvent<'e> {
    /// A task was released (timed, by a rule, or submitted at run time).
    Released {
        /// Mission time.
        time: f64,
        /// Task name.
        task: &'e str,
        /// Formula text.
        formula: &'e str,
    },
    /// A task submitted at run time was rejected.
    Rejected {
        /// Mission time.
        time: f64,
        /// Task name.
        task: &'e str,
        /// Why (e.g. the parse error with its column).
        error: &'e str,
    },
    /// Forecasts used by a search.
    Forecasts {
        /// Mission time.
        time: f64,
        /// One per target.
        forecasts: &'e [Forecast],
    },
    /// A replanning happened; `plan` is the plan in force afterwards, in execution order:
    /// (mission subtask, robots with their actions).
    Replanned {
        /// The event.
        event: &'e ReplanEvent,
        /// The plan in force.
        plan: &'e [(usize, Vec<(usize, String)>)],
    },
    /// A subtask started.
    Started {
        /// Mission time.
        time: f64,
        /// Mission subtask index.
        subtask: usize,
        /// Its proposition.
        proposition: &'e str,
        /// Its robots.
        robots: &'e [usize],
    },
    /// A subtask finished.
    Completed {
        /// Mission time.
        time: f64,
        /// Mission subtask index.
        subtask: usize,
        /// Its proposition.
        proposition: &'e str,
        /// Its robots.
        robots: &'e [usize],
    },
    /// A robot failed.
    Failed {
        /// Mission time.
        time: f64,
        /// Robot index.
        robot: usize,
    },
    /// Planning failed (live runs, [`PlanningFailure::Hold`]): robots not performing a subtask
    /// hold where they are and the loop tries again every step. Reported when holding starts
    /// and whenever the reason changes.
    Holding {
        /// Mission time.
        time: f64,
        /// Why planning failed.
        reason: &'e str,
    },
    /// Planning succeeded again after [`RunEvent::Holding`].
    Resumed {
        /// Mission time.
        time: f64,
        /// How long the robots were held, s.
        held_for: f64,
    },
    /// A moving target's first real position arrived (until then its subtasks wait).
    TargetAcquired {
        /// Mission time.
        time: f64,
        /// Target index.
        target: usize,
    },
    /// Subtasks wait because their target has not been observed yet (reported once per target).
    TargetAwaited {
        /// Mission time.
        time: f64,
        /// Target index.
        target: usize,
        /// Pending subtasks on it.
        subtasks: usize,
    },
    /// A target moved faster than its plausible top speed allows (a mocap swap or a
    /// teleport): its history, and so its velocity estimate, restart at the new position.
    TargetJumped {
        /// Mission time.
        time: f64,
        /// Target index.
        target: usize,
        /// The implied speed, m/s.
        speed: f64,
        /// The plausible top speed, m/s.
        limit: f64,
    },
}

/// The loop's only window on the world.
pub trait Link {
    /// Sends every robot its command for the step starting at `time`.
    fn dispatch(&mut self, time: f64, commands: &[Command]) -> Result<(), LinkError>;
    /// Advances to `time` (waits in real time, or simulates) and observes.
    fn observe(&mut self, time: f64) -> Result<Observation, LinkError>;
    /// Hears what the loop decided; the default ignores it.
    fn report(&mut self, _event: &RunEvent<'_>) {}
}

/// The simulated world: true target trajectories from the scene's generative model, robots
/// moving at max speed toward where their commanded target was at the start of the step
/// (pursuit of what was observed; ground robots around obstacles).
pub struct SimWorld {
    scenario: Scenario,
    truth: Vec<Vec<Point2<f64>>>,
    robots: Vec<Point2<f64>>,
    alive: Vec<bool>,
    commands: Vec<Command>,
    failures: Vec<(usize, f64)>,
    map: ObstacleMap,
    last_time: f64,
}

impl SimWorld {
    /// A world for `scenario` with target motion drawn from `seed`, over `steps` steps, and
    /// scheduled robot failures `(robot, time)`.
    pub fn new(
        scenario: &Scenario,
        seed: u64,
        steps: usize,
        failures: Vec<(usize, f64)>,
    ) -> SimWorld {
        SimWorld::with_speed_factor(scenario, seed, steps, failures, 1.0)
    }

    /// [`SimWorld::new`] with the targets moving `speed_factor` times as fast as the scene's
    /// model says (distribution shift: predictors and regions still assume the model).
    pub fn with_speed_factor(
        scenario: &Scenario,
        seed: u64,
        steps: usize,
        failures: Vec<(usize, f64)>,
        speed_factor: f64,
    ) -> SimWorld {
        SimWorld {
            truth: crate::predict::trajectory::world_trajectories_with(
                scenario,
                seed,
                steps,
                speed_factor,
            ),
            robots: scenario.robots.iter().map(|r| r.initial).collect(),
            alive: vec![true; scenario.robots.len()],
            commands: vec![Command::Idle; scenario.robots.len()],
            failures,
            map: batch::obstacle_map(scenario),
            scenario: scenario.clone(),
            last_time: 0.0,
        }
    }

    /// The true trajectories (for the oracle predictor and reports).
    pub fn truth(&self) -> &[Vec<Point2<f64>>] {
        &self.truth
    }

    fn target_at(&self, m: usize, time: f64) -> Point2<f64> {
        let k = (time / self.scenario.params.dt).round().max(0.0) as usize;
        let tr = &self.truth[m];
        tr[k.min(tr.len() - 1)]
    }

    fn step_robot(&mut self, n: usize, goal: Point2<f64>, dt: f64) {
        let p = self.robots[n];
        let speed = self.scenario.robot_type(n).max_speed;
        let ground = self.scenario.robot_type(n).mobility == Mobility::Ground;
        let (pf, gf) = ([p.x as f32, p.y as f32], [goal.x as f32, goal.y as f32]);
        let waypoint = if ground && !self.map.visible(pf, gf) {
            let from_goal = self.map.from_source(gf);
            self.map
                .nodes
                .iter()
                .enumerate()
                .filter(|(_, node)| {
                    self.map.visible(pf, **node)
                        && gpu_rollouts::geometry::distance(pf, **node) > 1e-3
                })
                .min_by(|a, b| {
                    let da = gpu_rollouts::geometry::distance(pf, *a.1) + from_goal.to_node[a.0];
                    let db = gpu_rollouts::geometry::distance(pf, *b.1) + from_goal.to_node[b.0];
                    da.total_cmp(&db)
                })
                .map_or(goal, |(_, n)| Point2::new(n[0] as f64, n[1] as f64))
        } else {
            goal
        };
        let d = waypoint - p;
        let step = speed * dt;
        self.robots[n] = if d.norm() <= step {
            waypoint
        } else {
            p + d * (step / d.norm())
        };
    }
}

impl Link for SimWorld {
    fn dispatch(&mut self, _time: f64, commands: &[Command]) -> Result<(), LinkError> {
        self.commands = commands.to_vec();
        Ok(())
    }

    fn observe(&mut self, time: f64) -> Result<Observation, LinkError> {
        let dt = time - self.last_time;
        self.last_time = time;
        let mut failures = Vec::new();
        for &(n, at) in &self.failures {
            if self.alive[n] && at <= time {
                self.alive[n] = false;
                failures.push(n);
            }
        }
        if dt > 0.0 {
            for n in 0..self.robots.len() {
                if !self.alive[n] {
                    continue;
                }
                if let Some(m) = self.commands[n].target() {
                    // Toward where the target was seen at the start of the step: a robot
                    // does not know where it will be.
                    let goal = self.target_at(m, time - dt);
                    self.step_robot(n, goal, dt);
                }
            }
        }
        let events = self
            .scenario
            .events
            .iter()
            .filter(|e| (e.at - time).abs() < 0.5 * self.scenario.params.dt)
            .flat_map(|e| e.observe.iter().cloned())
            .collect();
        Ok(Observation {
            robots: (0..self.robots.len())
                .map(|n| self.alive[n].then_some(self.robots[n]))
                .collect(),
            targets: (0..self.truth.len())
                .map(|m| Some(self.target_at(m, time)))
                .collect(),
            events,
            failures,
            submissions: Vec::new(),
            cancellations: Vec::new(),
        })
    }
}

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

impl ReplanProtocol {
    /// The name used on the command line and in results.
    pub fn name(self) -> &'static str {
        match self {
            ReplanProtocol::Full => "full",
            ReplanProtocol::EventOnly => "event-only",
        }
    }

    /// Parses [`ReplanProtocol::name`].
    pub fn parse(name: &str) -> Option<ReplanProtocol> {
        [ReplanProtocol::Full, ReplanProtocol::EventOnly]
            .into_iter()
            .find(|p| p.name() == name)
    }
}

/// What the loop does when planning fails (an infeasible moment, a backend error).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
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

/// Options of an online run.
#[derive(Debug, Clone)]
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
    /// How robots reach moving targets in the sampled worlds of Eval (and in open-loop
    /// executions of the experiments).
    pub execution: gpu_rollouts::Execution,
}

impl RunOptions {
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
            execution: gpu_rollouts::Execution::Rendezvous,
        }
    }
}

/// An executed subtask for the trace and the Gantt chart.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ExecutedSubtask {
    /// Proposition.
    pub proposition: String,
    /// Task name.
    pub task: String,
    /// Start, s.
    pub start: f64,
    /// End, s.
    pub end: f64,
    /// Robot names.
    pub robots: Vec<String>,
}

/// What a run produced.
#[derive(Debug, Clone, serde::Serialize)]
pub struct RunReport {
    /// Scene name.
    pub scene: String,
    /// Mean over subtasks of their completion time from mission start (weighted by priority
    /// when the run optimised the weighted makespan).
    pub average_makespan: f64,
    /// The paper's T̄: mean over the tasks completed of their completion time from mission
    /// start (the planner optimises the average over subtasks, `average_makespan`).
    #[serde(default)]
    pub task_average_makespan: f64,
    /// Subtasks done.
    pub subtasks_completed: usize,
    /// Subtasks released.
    pub subtasks_total: usize,
    /// Whether every task formula accepts the executed trace.
    pub trace_accepted: bool,
    /// Replanning events.
    pub replans: Vec<ReplanEvent>,
    /// Completion time per task name.
    pub completion_times: std::collections::BTreeMap<String, f64>,
    /// Executed subtasks.
    pub executed: Vec<ExecutedSubtask>,
    /// Mission time at the end, s.
    pub end_time: f64,
    /// Robots that failed, with the time.
    pub failures: Vec<(String, f64)>,
    /// Realised coverage of the CP regions per target (fraction of checked steps inside).
    pub coverage: Vec<(String, f64)>,
    /// Realised *joint* coverage per target: the fraction of checked predictions whose every
    /// checked step stayed inside the region.
    #[serde(default)]
    pub joint_coverage: Vec<(String, f64)>,
    /// With adaptive regions ([`RunOptions::adaptive`]): each moving target's final working
    /// failure level δ_t.
    #[serde(default)]
    pub adaptive_delta: Vec<(String, f64)>,
    /// Robot positions per step (for plots).
    #[serde(skip)]
    pub robot_tracks: Vec<Vec<Point2<f64>>>,
    /// Target positions per step (for plots).
    #[serde(skip)]
    pub target_tracks: Vec<Vec<Point2<f64>>>,
}

/// The mean of the task completion times (0 when none completed).
pub fn task_average(completion_times: &std::collections::BTreeMap<String, f64>) -> f64 {
    if completion_times.is_empty() {
        0.0
    } else {
        completion_times.values().sum::<f64>() / completion_times.len() as f64
    }
}

/// Builds the predictor's calibration for every target of a scene (normalised or union-bound
/// regions at the scene's δ on `size` trajectories of D_cal, σ fitted on D_tra, on the
/// [`crate::predict::Layout`] grid of prediction times; static targets get zero radii).
pub fn calibrate_scene(
    scenario: &Scenario,
    predictor: &dyn Predictor,
    rule: RegionRule,
    size: usize,
    horizon: usize,
) -> Result<Vec<Calibration>, crate::predict::PredictError> {
    let layout = crate::predict::Layout::for_scenario(scenario);
    if horizon != layout.horizon {
        return Err(crate::predict::PredictError::Model(format!(
            "calibration horizon {horizon} differs from the scene's {}",
            layout.horizon
        )));
    }
    (0..scenario.targets.len())
        .map(|m| {
            if scenario.targets[m].is_static() {
                return Ok(Calibration::zero(
                    rule,
                    scenario.params.delta,
                    horizon,
                    layout.times.clone(),
                ));
            }
            crate::predict::eval::score_table(
                scenario,
                predictor,
                m,
                size,
                crate::predict::dataset::DEFAULT_DATA_SEED,
                &layout.times,
            )
            .map(|t| t.calibration(rule, scenario.params.delta))
        })
        .collect()
}

/// The online planner state.
pub struct OnlinePlanner<'a> {
    scenario: &'a Scenario,
    backend: &'a dyn Backend,
    predictor: Box<dyn Predictor + 'a>,
    calibration: Vec<Calibration>,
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
    alive: Vec<bool>,
    released_tasks: Vec<bool>,
    fired_rules: Vec<bool>,
    observed: std::collections::BTreeSet<String>,
    replans: Vec<ReplanEvent>,
    failures: Vec<(String, f64)>,
    coverage: Vec<(usize, usize)>,
    joint_coverage: Vec<(usize, usize)>,
    pending_checks: Vec<PendingPrediction>,
    /// Per target: adaptive regions when [`RunOptions::adaptive`] is set (None: static target
    /// or fixed regions).
    adaptive: Vec<Option<crate::predict::AdaptiveRegions>>,
    robot_tracks: Vec<Vec<Point2<f64>>>,
    last_periodic: f64,
    search_counter: u64,
}

/// Online coverage monitoring: a prediction is checked every this many seconds…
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
    ) -> Result<Self, String> {
        let selected = crate::predict::shipped::select(scenario, None, None)
            .map_err(|e| format!("predictor: {e}"))?;
        OnlinePlanner::with_selected(scenario, backend, selected, opts)
    }

    /// A planner with a chosen predictor (see [`crate::predict::shipped::select`]): its stored
    /// calibration when it matches `opts`, else one computed now.
    pub fn with_selected(
        scenario: &'a Scenario,
        backend: &'a dyn Backend,
        selected: crate::predict::shipped::Selected,
        opts: RunOptions,
    ) -> Result<Self, String> {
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
    ) -> Result<Self, String> {
        let horizon = horizon_steps(scenario);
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
        let calibration = calibrate_scene(
            scenario,
            predictor.as_ref(),
            opts.region_rule,
            opts.calibration_size,
            horizon,
        )
        .map_err(|e| format!("calibration failed: {e}"))?;
        OnlinePlanner::with_calibration(scenario, backend, predictor, calibration, opts)
    }

    /// A planner with a given predictor and a precomputed calibration (one per target).
    pub fn with_calibration(
        scenario: &'a Scenario,
        backend: &'a dyn Backend,
        predictor: Box<dyn Predictor + 'a>,
        calibration: Vec<Calibration>,
        opts: RunOptions,
    ) -> Result<Self, String> {
        let horizon = horizon_steps(scenario);
        if calibration.len() != scenario.targets.len()
            || calibration
                .iter()
                .any(|c| c.horizon != horizon || c.radii.iter().any(|r| r.len() != horizon))
        {
            return Err(format!(
                "calibration: expected {} targets with {horizon}-step radii",
                scenario.targets.len()
            ));
        }
        let n = scenario.robots.len();
        let adaptive = match opts.adaptive {
            None => Vec::new(),
            Some(gamma) => {
                if !(gamma > 0.0 && gamma < 1.0) {
                    return Err(format!(
                        "adaptive regions: the step γ must lie in (0, 1), got {gamma}"
                    ));
                }
                let layout = crate::predict::Layout::for_scenario(scenario);
                (0..scenario.targets.len())
                    .map(|m| {
                        if scenario.targets[m].is_static() {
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
                        .map_err(|e| format!("adaptive regions: calibration failed: {e}"))
                    })
                    .collect::<Result<Vec<_>, String>>()?
            }
        };
        Ok(OnlinePlanner {
            scenario,
            backend,
            predictor,
            calibration,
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
            alive: vec![true; n],
            released_tasks: vec![false; scenario.tasks.len()],
            fired_rules: vec![false; scenario.rules.len()],
            observed: Default::default(),
            replans: Vec::new(),
            failures: Vec::new(),
            coverage: vec![(0, 0); scenario.targets.len()],
            joint_coverage: vec![(0, 0); scenario.targets.len()],
            pending_checks: Vec::new(),
            adaptive,
            robot_tracks: vec![Vec::new(); n],
            last_periodic: 0.0,
            search_counter: 0,
            opts,
        })
    }

    /// Forecasts of every target at step `k` from the histories.
    fn forecasts(&self, k: usize) -> Vec<Forecast> {
        let horizon = horizon_steps(self.scenario);
        let dt = self.scenario.params.dt;
        (0..self.scenario.targets.len())
            .map(|m| {
                let hist = &self.histories[m];
                let origin = hist
                    .last()
                    .copied()
                    .unwrap_or_else(|| self.scenario.targets[m].motion.start());
                let path = self
                    .predictor
                    .predict(m, hist, horizon)
                    .unwrap_or_else(|_| vec![origin; horizon]);
                let radius = if self.scenario.targets[m].is_static() {
                    vec![0.0; horizon]
                } else if let Some(Some(aci)) = self.adaptive.get(m) {
                    aci.planning_radii_at(k)
                } else {
                    self.calibration[m].radii_at(k).to_vec()
                };
                // v*: the fastest speed seen so far, and never below the slowest speed the
                // scene's motion model allows (the velocity known at t = 0, V_0 in the paper).
                let prior = self.scenario.targets[m]
                    .motion
                    .speed_bounds()
                    .map_or(0.0, |b| b.0);
                Forecast {
                    origin,
                    path,
                    radius,
                    max_speed: recent_top_speed(hist, dt).max(prior),
                }
            })
            .collect()
    }

    fn snapshots(&self, t: f64, forecasts: &[Forecast]) -> Vec<RobotSnapshot> {
        let dt = self.scenario.params.dt;
        let mut snaps: Vec<RobotSnapshot> = (0..self.scenario.robots.len())
            .map(|n| RobotSnapshot {
                alive: self.alive[n] && self.robot_seen[n],
                free_at: t,
                free_position: self.robot_pos[n],
            })
            .collect();
        for s in &self.mission.subtasks {
            if let SubtaskStatus::InProgress { start, robots, .. } = &s.status {
                let end = start + self.scenario.collaborations[s.collaboration].duration;
                let h = ((end - t) / dt).round().max(1.0) as usize;
                let f = &forecasts[s.target];
                let pos = f
                    .path
                    .get(h - 1)
                    .or(f.path.last())
                    .copied()
                    .unwrap_or(f.origin);
                for &n in robots {
                    snaps[n].free_at = end;
                    snaps[n].free_position = pos;
                }
            }
        }
        snaps
    }

    /// Whether target `m` is a moving target not observed yet (its subtasks wait).
    fn unseen(&self, m: usize) -> bool {
        !self.scenario.targets[m].is_static() && self.histories[m].is_empty()
    }

    /// The pending subtasks that can be planned now: not those on a target not observed yet,
    /// nor those after them in the precedence order.
    fn plannable(&self) -> Vec<usize> {
        let pending = self.mission.pending();
        let mut waiting: std::collections::BTreeSet<usize> = pending
            .iter()
            .copied()
            .filter(|&id| self.unseen(self.mission.subtasks[id].target))
            .collect();
        loop {
            let before = waiting.len();
            for &id in &pending {
                if !waiting.contains(&id)
                    && self.mission.predecessors(id).any(|p| waiting.contains(&p))
                {
                    waiting.insert(id);
                }
            }
            if waiting.len() == before {
                break;
            }
        }
        pending
            .into_iter()
            .filter(|id| !waiting.contains(id))
            .collect()
    }

    /// Reports, once per target, that pending subtasks wait for its first observation.
    fn report_awaited(&mut self, t: f64, link: &mut dyn Link) {
        for m in 0..self.scenario.targets.len() {
            if self.awaited[m] || !self.unseen(m) {
                continue;
            }
            let subtasks = self
                .mission
                .pending()
                .into_iter()
                .filter(|&id| self.mission.subtasks[id].target == m)
                .count();
            if subtasks > 0 {
                self.awaited[m] = true;
                link.report(&RunEvent::TargetAwaited {
                    time: t,
                    target: m,
                    subtasks,
                });
            }
        }
    }

    /// Builds the problem at `t` on fresh sample offsets (a new plan will be searched).
    fn build(&mut self, t: f64, forecasts: &[Forecast]) -> Result<PlanningProblem, String> {
        self.search_counter += 1;
        let seed = self.opts.mcts.seed ^ self.search_counter.wrapping_mul(0x9E37_79B9);
        self.build_with_seed(t, forecasts, seed)
    }

    /// Builds the problem at `t` on the current plan's sample offsets when it has a plan
    /// (common random numbers), else on fresh ones.
    fn build_for_current(
        &mut self,
        t: f64,
        forecasts: &[Forecast],
    ) -> Result<PlanningProblem, String> {
        match self.plan_seed {
            Some(seed) if !self.plan.is_empty() => self.build_with_seed(t, forecasts, seed),
            _ => self.build(t, forecasts),
        }
    }

    fn build_with_seed(
        &mut self,
        t: f64,
        forecasts: &[Forecast],
        seed: u64,
    ) -> Result<PlanningProblem, String> {
        let snaps = self.snapshots(t, forecasts);
        let opts = BuildOptions {
            t0: t,
            seed,
            use_regions: self.opts.use_regions,
            weighted: self.opts.weighted,
            execution: self.opts.execution,
        };
        batch::build_for(
            self.scenario,
            &self.mission,
            self.plannable(),
            &snaps,
            forecasts,
            &self.map,
            &opts,
        )
        .map_err(|e| e.to_string())
    }

    /// The current plan as assignments of `pp`, if every step is still feasible.
    fn current_assignments(&self, pp: &PlanningProblem) -> Option<Vec<Assignment>> {
        let mut out = Vec::new();
        for (id, group) in &self.plan {
            let Some(j) = pp.subtask_ids.iter().position(|x| x == id) else {
                continue; // started or done since
            };
            let s = &pp.problem.subtasks[j];
            let mask = group.iter().fold(0u64, |m, (n, _)| m | (1 << n));
            let g = (s.group_start..s.group_start + s.group_count)
                .find(|&g| pp.problem.groups[g as usize] == mask)?;
            out.push(Assignment {
                subtask: j as u16,
                group: g,
            });
        }
        (out.len() == pp.subtask_ids.len()).then_some(out)
    }

    /// The current plan's (η*_t, mean) on `pp`, over every subtask not done
    /// ([`OnlinePlanner::whole_plan_value`]).
    fn evaluate(
        &self,
        pp: &PlanningProblem,
        assigned: Vec<Assignment>,
    ) -> Result<(f64, f64), String> {
        let out = self
            .backend
            .run(&pp.problem, &[PlanRequest { assigned, seed: 0 }])
            .map_err(|e| e.to_string())?;
        Ok((
            self.whole_plan_value(pp, out[0].cvar as f64),
            self.whole_plan_value(pp, out[0].mean as f64),
        ))
    }

    /// Weight of a mission subtask in the objective (its task's priority when the run
    /// optimises the weighted makespan).
    fn weight_of(&self, id: usize) -> f64 {
        if self.opts.weighted {
            self.mission.tasks[self.mission.subtasks[id].task].priority
        } else {
            1.0
        }
    }

    /// The subtasks in progress at `t` as fixed terms of the average makespan:
    /// (Σ w·(end − t)⁺, Σ w).
    fn in_progress_terms(&self, t: f64) -> (f64, f64) {
        let (mut sum, mut weight) = (0.0, 0.0);
        for (id, s) in self.mission.subtasks.iter().enumerate() {
            if let SubtaskStatus::InProgress { start, .. } = &s.status {
                if self.mission.tasks[s.task].cancelled {
                    continue;
                }
                let end = start + self.scenario.collaborations[s.collaboration].duration;
                let w = self.weight_of(id);
                sum += w * (end - t).max(0.0);
                weight += w;
            }
        }
        (sum, weight)
    }

    /// Turns a value of `pp`'s objective (the weighted average over its pending subtasks of
    /// `end − t`) into the same average over every subtask not done, those in progress
    /// entering as fixed remaining terms. The map is affine and increasing, so it carries
    /// CVaR and mean over exactly, and η* (which eq. (8) rescales over the subtasks not done)
    /// and η*_t always average over the same set: a subtask that starts moves from the
    /// pending terms to the fixed ones without changing the value.
    fn whole_plan_value(&self, pp: &PlanningProblem, pending_value: f64) -> f64 {
        let pending: f64 = pp.problem.subtasks.iter().map(|s| s.weight as f64).sum();
        let (fixed, fixed_weight) = self.in_progress_terms(pp.problem.t0 as f64);
        if pending + fixed_weight <= 0.0 {
            return pending_value;
        }
        (pending * pending_value + fixed) / (pending + fixed_weight)
    }

    fn adopt(&mut self, pp: &PlanningProblem, result: &SearchResult) {
        self.plan_seed = Some(pp.seed);
        self.plan = result
            .best
            .iter()
            .map(|a| {
                (
                    pp.subtask_ids[a.subtask as usize],
                    pp.groups[a.group as usize].clone(),
                )
            })
            .collect();
        self.eta_star = self.whole_plan_value(pp, result.eta as f64);
    }

    fn replan(
        &mut self,
        t: f64,
        k: usize,
        reason: ReplanReason,
        force: bool,
        link: &mut dyn Link,
    ) -> Result<(), String> {
        if self.plannable().is_empty() {
            self.plan.clear();
            return Ok(());
        }
        let forecasts = self.forecasts(k);
        let pp = self.build(t, &forecasts)?;
        let current = self.current_assignments(&pp);
        let scored_current = match &current {
            Some(a) => self.evaluate(&pp, a.clone())?,
            None => (f64::INFINITY, f64::INFINITY),
        };
        self.search_and_adopt(
            t,
            reason,
            force || current.is_none(),
            &pp,
            &forecasts,
            scored_current,
            link,
        )
    }

    /// Searches on `pp` and adopts the result when `force`d or better than the current plan's
    /// η*_t on the same problem (`current` = its (η*_t, mean), ∞ when there is none).
    #[allow(clippy::too_many_arguments)]
    fn search_and_adopt(
        &mut self,
        t: f64,
        reason: ReplanReason,
        force: bool,
        pp: &PlanningProblem,
        forecasts: &[Forecast],
        current: (f64, f64),
        link: &mut dyn Link,
    ) -> Result<(), String> {
        let (eta_current, mean_current) = current;
        link.report(&RunEvent::Forecasts { time: t, forecasts });
        let mut params = self.opts.mcts.clone();
        params.seed ^= self.search_counter;
        let started = std::time::Instant::now();
        let result = crate::baselines::search(
            self.opts.search,
            &pp.problem,
            &pp.vstar,
            self.backend,
            &params,
        )
        .map_err(|e| e.to_string())?;
        let eta_new = self.whole_plan_value(pp, result.eta as f64);
        let adopted = force || eta_new < eta_current;
        if adopted {
            self.adopt(pp, &result);
        }
        // Rejected: the current plan and its η* stay (Alg. 2); η* keeps decreasing with time.
        self.replans.push(ReplanEvent {
            time: t,
            reason,
            adopted,
            nodes: result.nodes,
            eta_new,
            mean_new: self.whole_plan_value(pp, result.mean as f64),
            eta_current,
            mean_current,
            pending: pp.subtask_ids.len(),
            search_s: started.elapsed().as_secs_f64(),
        });
        if let Some(event) = self.replans.last() {
            link.report(&RunEvent::Replanned {
                event,
                plan: &self.plan,
            });
        }
        Ok(())
    }

    /// Runs the whole mission against `link`, calling `progress` once per step.
    pub fn run(
        &mut self,
        link: &mut dyn Link,
        progress: &mut dyn FnMut(&Progress),
    ) -> Result<RunReport, String> {
        let dt = self.scenario.params.dt;
        let mut k = 0usize;
        loop {
            let t = k as f64 * dt;
            let obs = link.observe(t).map_err(|e| e.to_string())?;
            obs.check(self.scenario, t).map_err(|e| e.to_string())?;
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
                    if let Some((since, _)) = self.holding.take() {
                        link.report(&RunEvent::Resumed {
                            time: t,
                            held_for: t - since,
                        });
                    }
                }
                Err(e) => match self.opts.on_planning_failure {
                    PlanningFailure::Stop => return Err(e),
                    PlanningFailure::Hold => self.hold(t, e, link),
                },
            }
            self.start_ready(t, link);
            let commands = self.commands(t);
            link.dispatch(t, &commands).map_err(|e| e.to_string())?;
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
    ) -> Result<(PlanningProblem, SearchResult), String> {
        let pp = self.initial_problem(link)?;
        let result = crate::baselines::search(
            self.opts.search,
            &pp.problem,
            &pp.vstar,
            self.backend,
            &self.opts.mcts,
        )
        .map_err(|e| e.to_string())?;
        Ok((pp, result))
    }

    /// Observes t = 0, releases the static tasks and builds the flat problem of the first search.
    pub fn initial_problem(&mut self, link: &mut dyn Link) -> Result<PlanningProblem, String> {
        let obs = link.observe(0.0).map_err(|e| e.to_string())?;
        obs.check(self.scenario, 0.0).map_err(|e| e.to_string())?;
        self.ingest(0.0, &obs, link);
        self.release(0.0, &obs, link)?;
        let forecasts = self.forecasts(0);
        self.build(0.0, &forecasts)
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

    /// Starts target `m`'s history afresh at step `k` with position `p` (first sighting or a
    /// jump): predictions made before it are not checked against the new track.
    fn restart_history(&mut self, m: usize, k: usize, p: Point2<f64>) {
        self.histories[m] = vec![p];
        self.history_origin[m] = k;
        self.target_tracks[m].push(p);
        self.pending_checks.retain(|c| c.target != m);
    }

    /// Takes the observation of step `t`: target histories (from the first real position on;
    /// a stale target repeats its last position, filled in by interpolation once it is seen
    /// again; a jump restarts its history), robot positions, events and coverage checks.
    /// Returns whether a robot or target was seen for the first time (or jumped) after the
    /// first step, so that work waiting for it can be planned.
    fn ingest(&mut self, t: f64, obs: &Observation, link: &mut dyn Link) -> bool {
        let dt = self.scenario.params.dt;
        let k = (t / dt).round() as usize;
        let mut newly = false;
        for m in 0..self.histories.len() {
            let observed = obs.targets.get(m).copied().flatten();
            if self.scenario.targets[m].is_static() {
                // A static target's position is the scene's: known, not invented.
                let p = observed
                    .or_else(|| self.histories[m].last().copied())
                    .unwrap_or_else(|| self.scenario.targets[m].motion.start());
                if self.histories[m].is_empty() {
                    self.history_origin[m] = k;
                }
                self.histories[m].push(p);
                self.target_tracks[m].push(p);
                continue;
            }
            match (observed, self.last_seen[m]) {
                (None, _) => {
                    // Stale: hold the last known position (nothing while never seen).
                    if let Some(&last) = self.histories[m].last() {
                        self.histories[m].push(last);
                        self.target_tracks[m].push(last);
                    }
                }
                (Some(p), None) => {
                    self.restart_history(m, k, p);
                    link.report(&RunEvent::TargetAcquired { time: t, target: m });
                    newly |= k > 0;
                }
                (Some(p), Some((k0, p0))) => {
                    let gap = k.saturating_sub(k0).max(1);
                    let elapsed = gap as f64 * dt;
                    let distance = (p - p0).norm();
                    let limit = crate::tracking::MotionLimit::for_role(
                        self.scenario,
                        crate::tracking::Role::Target(m),
                    );
                    if limit.is_jump(distance, elapsed) {
                        self.restart_history(m, k, p);
                        link.report(&RunEvent::TargetJumped {
                            time: t,
                            target: m,
                            speed: distance / elapsed,
                            limit: limit.speed,
                        });
                        newly = true;
                    } else {
                        // Steps k0+1 … k−1 repeated p0 while stale: interpolate them.
                        let origin = self.history_origin[m];
                        for j in 1..gap {
                            let at = p0 + (p - p0) * (j as f64 / gap as f64);
                            if let Some(h) = self.histories[m].get_mut(k0 + j - origin) {
                                *h = at;
                            }
                        }
                        self.histories[m].push(p);
                        self.target_tracks[m].push(p);
                    }
                }
            }
            if observed.is_some() {
                self.last_seen[m] = observed.map(|p| (k, p));
            }
        }
        for (n, p) in obs.robots.iter().enumerate().take(self.robot_pos.len()) {
            if let Some(p) = p {
                self.robot_pos[n] = *p;
                if !self.robot_seen[n] {
                    self.robot_seen[n] = true;
                    newly |= k > 0;
                }
            }
            self.robot_tracks[n].push(self.robot_pos[n]);
        }
        self.observed.extend(obs.events.iter().cloned());
        // Online coverage monitoring: was each target inside the region predicted for now?
        // A prediction is resolved once its last checked step has arrived; adaptive regions
        // then learn whether it held jointly.
        let k = (t / dt).round() as usize;
        let mut still = Vec::new();
        for mut p in std::mem::take(&mut self.pending_checks) {
            let m = p.target;
            for &(due, centre, radius) in &p.checks {
                if due == k {
                    // The history may have restarted after a jump: no truth, no check.
                    let Some(&truth) = k
                        .checked_sub(self.history_origin[m])
                        .and_then(|i| self.histories[m].get(i))
                    else {
                        continue;
                    };
                    let inside = (truth - centre).norm() <= radius;
                    self.coverage[m].0 += usize::from(inside);
                    self.coverage[m].1 += 1;
                    p.inside &= inside;
                }
            }
            if p.checks.last().is_some_and(|c| c.0 > k) {
                still.push(p);
                continue;
            }
            self.joint_coverage[m].0 += usize::from(p.inside);
            self.joint_coverage[m].1 += 1;
            if let Some(Some(aci)) = self.adaptive.get_mut(m) {
                aci.update(p.inside);
            }
        }
        self.pending_checks = still;
        if k.is_multiple_of(((COVERAGE_PERIOD / dt).round() as usize).max(1)) {
            let horizon =
                horizon_steps(self.scenario).min((COVERAGE_HORIZON / dt).round() as usize);
            for (m, f) in self.forecasts(k).iter().enumerate() {
                if self.scenario.targets[m].is_static() || self.histories[m].is_empty() {
                    continue;
                }
                let checks = (1..=horizon)
                    .step_by(((COVERAGE_SPACING / dt).round() as usize).max(1))
                    .map(|h| (k + h, f.path[h - 1], f.radius[h - 1]))
                    .collect();
                self.pending_checks.push(PendingPrediction {
                    target: m,
                    checks,
                    inside: true,
                });
            }
        }
        newly
    }

    fn apply_failures(&mut self, t: f64, obs: &Observation, link: &mut dyn Link) -> bool {
        let mut any = false;
        for &n in &obs.failures {
            if n >= self.alive.len() || !self.alive[n] {
                continue;
            }
            self.alive[n] = false;
            any = true;
            link.report(&RunEvent::Failed { time: t, robot: n });
            self.failures
                .push((self.scenario.robots[n].name.clone(), t));
            for s in &mut self.mission.subtasks {
                if let SubtaskStatus::InProgress { robots, .. } = &s.status
                    && robots.contains(&n)
                {
                    s.status = SubtaskStatus::Pending;
                }
            }
        }
        any
    }

    fn release(&mut self, t: f64, obs: &Observation, link: &mut dyn Link) -> Result<bool, String> {
        let mut any = false;
        for (i, task) in self.scenario.tasks.iter().enumerate() {
            if !self.released_tasks[i] && task.release <= t + 1e-9 {
                self.released_tasks[i] = true;
                self.mission
                    .release(self.scenario, &task.name, &task.formula, t, task.priority)
                    .map_err(|e| e.to_string())?;
                link.report(&RunEvent::Released {
                    time: t,
                    task: &task.name,
                    formula: &task.formula,
                });
                any = true;
            }
        }
        for (i, rule) in self.scenario.rules.iter().enumerate() {
            if !self.fired_rules[i] && rule.when.iter().all(|w| self.observed.contains(w)) {
                self.fired_rules[i] = true;
                self.mission
                    .release(self.scenario, &rule.name, &rule.then, t, rule.priority)
                    .map_err(|e| e.to_string())?;
                link.report(&RunEvent::Released {
                    time: t,
                    task: &rule.name,
                    formula: &rule.then,
                });
                any = true;
            }
        }
        for (name, formula, priority) in &obs.submissions {
            // A rejected submission loses nothing already accepted; the link hears why.
            match self
                .mission
                .release(self.scenario, name, formula, t, *priority)
            {
                Ok(_) => {
                    link.report(&RunEvent::Released {
                        time: t,
                        task: name,
                        formula,
                    });
                    any = true;
                }
                Err(e) => link.report(&RunEvent::Rejected {
                    time: t,
                    task: name,
                    error: &e.to_string(),
                }),
            }
        }
        if !obs.cancellations.is_empty() {
            for task in &mut self.mission.tasks {
                task.cancelled |= obs.cancellations.contains(&task.name);
            }
            let mission = &self.mission;
            self.plan
                .retain(|(id, _)| !mission.tasks[mission.subtasks[*id].task].cancelled);
        }
        Ok(any)
    }

    /// Finishes subtasks whose duration elapsed; returns those that finished now.
    fn advance_execution(&mut self, t: f64, link: &mut dyn Link) -> Vec<usize> {
        let mut completed = Vec::new();
        for (i, s) in self.mission.subtasks.iter_mut().enumerate() {
            if let SubtaskStatus::InProgress { start, robots, .. } = &s.status {
                let end = start + self.scenario.collaborations[s.collaboration].duration;
                if end <= t + 1e-9 {
                    let robots = robots.clone();
                    link.report(&RunEvent::Completed {
                        time: end,
                        subtask: i,
                        proposition: &s.proposition,
                        robots: &robots,
                    });
                    s.status = SubtaskStatus::Done {
                        start: *start,
                        end,
                        robots,
                    };
                    completed.push(i);
                }
            }
        }
        if !completed.is_empty() {
            self.plan
                .retain(|(id, _)| self.mission.subtasks[*id].status == SubtaskStatus::Pending);
        }
        completed
    }

    /// η* −= dt each step; on completions, eq. (8) with Ω_ι already including Ω_c:
    /// η ← η·r/(r − c), r the (weight of the) subtasks counted before. The subtasks counted
    /// are those η*_t averages over: in progress, or pending and plannable.
    fn update_eta(&mut self, completed: &[usize], dt: f64, k: usize) {
        if k == 0 || !self.eta_star.is_finite() {
            return;
        }
        self.eta_star = (self.eta_star - dt).max(0.0);
        if completed.is_empty() {
            return;
        }
        let in_progress = self.in_progress_terms(k as f64 * dt).1;
        let plannable: f64 = self.plannable().iter().map(|&id| self.weight_of(id)).sum();
        let after = in_progress + plannable;
        let done: f64 = completed.iter().map(|&id| self.weight_of(id)).sum();
        if after > 0.0 {
            self.eta_star *= (after + done) / after;
        }
    }

    fn maybe_replan(&mut self, t: f64, k: usize, link: &mut dyn Link) -> Result<(), String> {
        if self.plannable().is_empty() {
            return Ok(());
        }
        if let Some(period) = self.opts.periodic {
            if t - self.last_periodic >= period - 1e-9 {
                self.last_periodic = t;
                return self.replan(t, k, ReplanReason::Periodic, false, link);
            }
            return Ok(());
        }
        let forecasts = self.forecasts(k);
        let pp = self.build_for_current(t, &forecasts)?;
        let Some(current) = self.current_assignments(&pp) else {
            return self.search_and_adopt(
                t,
                ReplanReason::RobotFailure,
                true,
                &pp,
                &forecasts,
                (f64::INFINITY, f64::INFINITY),
                link,
            );
        };
        if self.opts.protocol == ReplanProtocol::EventOnly {
            return Ok(());
        }
        let scored = self.evaluate(&pp, current)?;
        if scored.0 > (1.0 + self.scenario.params.gamma) * self.eta_star {
            // Search on the problem just evaluated: same forecasts, same samples as η*_t.
            self.search_and_adopt(
                t,
                ReplanReason::Degradation,
                false,
                &pp,
                &forecasts,
                scored,
                link,
            )?;
        }
        Ok(())
    }

    /// The first not-yet-started subtask of robot `n`'s local plan.
    fn current_of(&self, n: usize) -> Option<(usize, String)> {
        self.plan
            .iter()
            .find(|(_, g)| g.iter().any(|(r, _)| *r == n))
            .map(|(id, g)| {
                (
                    *id,
                    g.iter()
                        .find(|(r, _)| *r == n)
                        .map(|(_, a)| a.clone())
                        .unwrap_or_default(),
                )
            })
    }

    fn in_progress_of(&self, n: usize) -> Option<usize> {
        self.mission.subtasks.iter().position(|s| matches!(&s.status, SubtaskStatus::InProgress { robots, .. } if robots.contains(&n)))
    }

    fn start_ready(&mut self, t: f64, link: &mut dyn Link) {
        let prox = self.scenario.params.proximity;
        let mut started = Vec::new();
        for (id, group) in &self.plan {
            let s = &self.mission.subtasks[*id];
            let target_pos = *self.histories[s.target]
                .last()
                .unwrap_or(&self.scenario.targets[s.target].motion.start());
            let all_here = group.iter().all(|(n, _)| {
                self.alive[*n]
                    && self.in_progress_of(*n).is_none()
                    && self.current_of(*n).map(|c| c.0) == Some(*id)
                    && (self.robot_pos[*n] - target_pos).norm() <= prox + 1e-9
            });
            let preds_started = self
                .mission
                .predecessors(*id)
                .all(|p| self.mission.subtasks[p].status != SubtaskStatus::Pending);
            let exclusive_free = self.mission.exclusive_with(*id).all(|o| {
                !matches!(
                    self.mission.subtasks[o].status,
                    SubtaskStatus::InProgress { .. }
                )
            }) && !started
                .iter()
                .any(|(o, _)| self.mission.exclusive_with(*id).any(|e| e == *o));
            let appeared = self.scenario.targets[s.target].appears_at <= t;
            if all_here && preds_started && exclusive_free && appeared {
                started.push((*id, group.clone()));
            }
        }
        for (id, group) in started {
            let (robots, actions): (Vec<usize>, Vec<String>) = group.into_iter().unzip();
            link.report(&RunEvent::Started {
                time: t,
                subtask: id,
                proposition: &self.mission.subtasks[id].proposition,
                robots: &robots,
            });
            self.mission.subtasks[id].status = SubtaskStatus::InProgress {
                start: t,
                robots,
                actions,
            };
            self.plan.retain(|(p, _)| *p != id);
        }
    }

    fn commands(&self, _t: f64) -> Vec<Command> {
        let prox = self.scenario.params.proximity;
        (0..self.scenario.robots.len())
            .map(|n| {
                if !self.alive[n] {
                    return Command::Idle;
                }
                if let Some(id) = self.in_progress_of(n) {
                    let s = &self.mission.subtasks[id];
                    let action = match &s.status {
                        SubtaskStatus::InProgress {
                            robots, actions, ..
                        } => robots
                            .iter()
                            .position(|&r| r == n)
                            .map(|i| actions[i].clone())
                            .unwrap_or_default(),
                        _ => String::new(),
                    };
                    return Command::Perform {
                        target: s.target,
                        subtask: id,
                        action,
                    };
                }
                match self.current_of(n) {
                    None => Command::Idle,
                    Some((id, _)) => {
                        let m = self.mission.subtasks[id].target;
                        let at = self.histories[m]
                            .last()
                            .is_some_and(|p| (self.robot_pos[n] - p).norm() <= prox);
                        if at {
                            Command::Wait {
                                target: m,
                                subtask: id,
                            }
                        } else {
                            Command::GoTo {
                                target: m,
                                subtask: id,
                            }
                        }
                    }
                }
            })
            .collect()
    }

    fn report(&self, t: f64) -> RunReport {
        let names = |robots: &[usize]| {
            robots
                .iter()
                .map(|&n| self.scenario.robots[n].name.clone())
                .collect()
        };
        let mut executed = Vec::new();
        for s in &self.mission.subtasks {
            if let SubtaskStatus::Done { start, end, robots } = &s.status {
                executed.push(ExecutedSubtask {
                    proposition: s.proposition.clone(),
                    task: self.mission.tasks[s.task].name.clone(),
                    start: *start,
                    end: *end,
                    robots: names(robots),
                });
            }
        }
        let (mut sum, mut weights) = (0.0, 0.0);
        for (id, s) in self.mission.subtasks.iter().enumerate() {
            if let SubtaskStatus::Done { end, .. } = s.status {
                let w = self.weight_of(id);
                sum += w * end;
                weights += w;
            }
        }
        let completion_times: std::collections::BTreeMap<String, f64> =
            (0..self.mission.tasks.len())
                .filter_map(|k| {
                    self.mission
                        .task_completion(k)
                        .map(|c| (self.mission.tasks[k].name.clone(), c))
                })
                .collect();
        let task_average_makespan = task_average(&completion_times);
        let trace: Vec<crate::poset::TraceEntry> = executed
            .iter()
            .map(|e| crate::poset::TraceEntry::new([e.proposition.clone()], e.start, e.end))
            .collect();
        let formulas: Vec<crate::ltl::CoSafe> = self
            .mission
            .tasks
            .iter()
            .filter(|t| !t.cancelled)
            .map(|t| t.formula.clone())
            .collect();
        let trace_accepted = self.mission.complete()
            && crate::poset::check_trace(&formulas, &trace).unwrap_or(false);
        RunReport {
            scene: self.scenario.name.clone(),
            average_makespan: if weights > 0.0 { sum / weights } else { 0.0 },
            task_average_makespan,
            subtasks_completed: executed.len(),
            subtasks_total: self.mission.subtasks.len(),
            trace_accepted,
            replans: self.replans.clone(),
            completion_times,
            executed,
            end_time: t,
            failures: self.failures.clone(),
            coverage: self.fractions(&self.coverage),
            joint_coverage: self.fractions(&self.joint_coverage),
            adaptive_delta: self
                .adaptive
                .iter()
                .enumerate()
                .filter_map(|(m, a)| {
                    a.as_ref()
                        .map(|a| (self.scenario.targets[m].name.clone(), a.delta_now()))
                })
                .collect(),
            robot_tracks: self.robot_tracks.clone(),
            target_tracks: self.target_tracks.clone(),
        }
    }
}

impl OnlinePlanner<'_> {
    /// (target name, hits / checks) for every target with at least one check.
    fn fractions(&self, counts: &[(usize, usize)]) -> Vec<(String, f64)> {
        counts
            .iter()
            .enumerate()
            .filter(|(_, c)| c.1 > 0)
            .map(|(m, c)| {
                (
                    self.scenario.targets[m].name.clone(),
                    c.0 as f64 / c.1 as f64,
                )
            })
            .collect()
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

/// Prediction horizon of a scene in steps.
pub fn horizon_steps(scenario: &Scenario) -> usize {
    ((scenario.params.horizon / scenario.params.dt).round() as usize).max(1)
}
