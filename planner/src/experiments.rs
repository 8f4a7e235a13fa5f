//! The paper's experiments: the comparison of Table I (`compare`), the scalability study of
//! Table II (`scale`) and the convergence curves of Fig. 3 (`convergence`).
//!
//! Every run is reproducible from a seed: sample `i` draws its true target trajectories from
//! `seed + 1 + i`, the same for every method, so methods are compared on identical worlds.

use std::time::Duration;

use nalgebra::Point2;
use rayon::prelude::*;

use crate::baselines::Method;
use crate::judge::judge_plan;
use crate::online::{OnlinePlanner, ReplanProtocol, RunOptions, SimWorld};
use crate::predict::shipped::PredictorChoice;
use crate::predict::{Frozen, Oracle, Predictor};
use crate::scene::Scenario;
use gpu_rollouts::Backend;

/// Where the comparison plans.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Mode {
    /// Plan once at t = 0, execute the plan open-loop against each sampled world.
    T0,
    /// Run the whole online loop in each sampled world.
    Online,
}

/// Mean and unbiased sample variance (n − 1 in the denominator; 0 for fewer than 2 values).
pub fn mean_variance(xs: &[f64]) -> (f64, f64) {
    if xs.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let n = xs.len() as f64;
    let mean = xs.iter().sum::<f64>() / n;
    let var = if xs.len() < 2 {
        0.0
    } else {
        xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0)
    };
    (mean, var)
}

/// One method's row of Table I.
#[derive(Debug, Clone, serde::Serialize)]
pub struct MethodStats {
    /// Method name.
    pub name: String,
    /// Mean of the average makespan over the samples, s.
    pub mean: f64,
    /// Variance of the average makespan over the samples, s².
    pub variance: f64,
    /// Time to the first solution of the t = 0 search, s.
    pub first_solution_s: f64,
    /// Time of the last improvement of the t = 0 search, s.
    pub convergence_s: f64,
    /// Samples that completed every subtask.
    pub completed: usize,
    /// Samples run.
    pub samples: usize,
    /// Replanning protocol the method ran under (`full` or `event-only`; online mode only
    /// replans, t0 mode plans once).
    pub protocol: &'static str,
    /// Online mode: worlds in which planning failed at some moment, so that the robots were
    /// held and planning retried (as a live bridge does) instead of the run ending.
    pub held_worlds: usize,
    /// Online mode: seconds held, summed over those worlds.
    pub held_s: f64,
}

/// Which replanning protocol each method of a comparison runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum ProtocolChoice {
    /// The paper's: Ours and its variants run Alg. 2 (with the degradation trigger); the
    /// static baselines NTP, MILP and BnB "simply replan when environmental changes occur"
    /// (event-only).
    #[default]
    Paper,
    /// Alg. 2 for every method.
    Full,
    /// Event-only for every method.
    EventOnly,
}

named_variants!(ProtocolChoice {
    Paper => "paper",
    Full => "full",
    EventOnly => "event-only",
});

impl ProtocolChoice {
    /// The protocol `method` runs under this choice.
    pub fn for_method(self, method: Method) -> ReplanProtocol {
        match self {
            ProtocolChoice::Full => ReplanProtocol::Full,
            ProtocolChoice::EventOnly => ReplanProtocol::EventOnly,
            ProtocolChoice::Paper => match method {
                Method::Ntp | Method::Milp | Method::Bnb => ReplanProtocol::EventOnly,
                _ => ReplanProtocol::Full,
            },
        }
    }
}

/// Options of a comparison.
#[derive(Debug, Clone)]
pub struct CompareOptions {
    /// Methods to run, in order.
    pub methods: Vec<Method>,
    /// Number of sampled worlds.
    pub samples: usize,
    /// t = 0 or online.
    pub mode: Mode,
    /// Base seed.
    pub seed: u64,
    /// Search options for every method (budget, iterations, region rule…).
    pub run: RunOptions,
    /// Replanning protocol per method (online mode).
    pub protocol: ProtocolChoice,
    /// Predictor of Ours, NU and Ours-P10 (None: the scene's default, see
    /// [`crate::predict::shipped::select`]).
    pub predictor: Option<PredictorChoice>,
    /// Which of the sampled worlds this process runs ([`Shard::WHOLE`]: all).
    pub shard: Shard,
    /// Where the recurrent predictors' weights are (`<dir>/<scene>/<kind>.safetensors`);
    /// `None`: the shipped ones.
    pub weights: Option<std::path::PathBuf>,
    /// How the sampled worlds depart from the scene's motion models, which the predictors
    /// were trained and calibrated on ([`WorldShift::NONE`]: they do not).
    pub world: WorldShift,
}

/// A misspecified world: targets faster and noisier than the motion models the predictors
/// were trained and calibrated on say. Only the worlds change; every planner keeps the scene.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct WorldShift {
    /// Every drawn target speed is multiplied by this.
    pub speed: f64,
    /// Every waypoint noise is multiplied by this.
    pub noise: f64,
}

impl WorldShift {
    /// Worlds drawn from the scene's own models.
    pub const NONE: WorldShift = WorldShift {
        speed: 1.0,
        noise: 1.0,
    };

    /// The scene the worlds are drawn from: `scenario` with its waypoint noise scaled (itself,
    /// not a copy, when the noise is not shifted). The speed is applied as worlds are drawn.
    pub fn world_scene(self, scenario: &Scenario) -> std::borrow::Cow<'_, Scenario> {
        if self.noise == 1.0 {
            std::borrow::Cow::Borrowed(scenario)
        } else {
            std::borrow::Cow::Owned(scenario.with_waypoint_noise_factor(self.noise))
        }
    }
}

impl Default for WorldShift {
    fn default() -> Self {
        WorldShift::NONE
    }
}

/// Which part of a sweep one process runs: the items `i` with `i mod count = index`. Items
/// keep their own seeds ([`world_seed`]), so the parts of a sweep, merged, are the sweep.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Shard {
    /// This part, from 0.
    pub index: usize,
    /// How many parts.
    pub count: usize,
}

/// A `--shard` value that is not `K/N` with 1 ≤ K ≤ N.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("shard `{0}`: expected K/N with 1 <= K <= N, e.g. 2/8")]
pub struct ShardError(pub String);

impl Shard {
    /// The whole sweep.
    pub const WHOLE: Shard = Shard { index: 0, count: 1 };

    /// Whether item `i` is in this part.
    pub fn owns(self, i: usize) -> bool {
        i % self.count == self.index
    }
}

impl std::str::FromStr for Shard {
    type Err = ShardError;
    /// `K/N`, K counted from 1 (as in a job array's task id).
    fn from_str(s: &str) -> Result<Shard, ShardError> {
        let bad = || ShardError(s.to_string());
        let (k, n) = s.split_once('/').ok_or_else(bad)?;
        let k: usize = k.trim().parse().map_err(|_| bad())?;
        let n: usize = n.trim().parse().map_err(|_| bad())?;
        if k == 0 || k > n {
            return Err(bad());
        }
        Ok(Shard {
            index: k - 1,
            count: n,
        })
    }
}

impl std::fmt::Display for Shard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.index + 1, self.count)
    }
}

/// One method's raw results in a comparison: its t = 0 search and the realised average
/// makespan of each sampled world it ran. What [`MethodStats`] summarises, and what the
/// parts of a sharded comparison hold.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MethodValues {
    /// Method name.
    pub name: String,
    /// Replanning protocol (see [`MethodStats::protocol`]).
    pub protocol: String,
    /// Time to the first solution of the t = 0 search, s.
    pub first_solution_s: f64,
    /// Time of the last improvement of the t = 0 search, s.
    pub convergence_s: f64,
    /// `(world index, average makespan)`, in world order; `None` when a subtask was left
    /// undone. Worlds skipped after Ctrl-C are absent.
    pub values: Vec<(usize, Option<f64>)>,
    /// `(world index, seconds held)` of the online worlds whose robots were held after a
    /// planning failure (parts written before holds were counted have none).
    #[serde(default)]
    pub held: Vec<(usize, f64)>,
}

impl MethodValues {
    /// The row of Table I these values give (worlds in index order, as one process runs
    /// them, so a merged sweep gives the same numbers to the bit).
    pub fn stats(&self) -> MethodStats {
        let mut values = self.values.clone();
        values.sort_by_key(|(i, _)| *i);
        let done: Vec<f64> = values.iter().filter_map(|(_, v)| *v).collect();
        let (mean, variance) = mean_variance(&done);
        let mut held = self.held.clone();
        held.sort_by_key(|(i, _)| *i);
        MethodStats {
            name: self.name.clone(),
            mean,
            variance,
            first_solution_s: self.first_solution_s,
            convergence_s: self.convergence_s,
            completed: done.len(),
            samples: values.len(),
            protocol: protocol_name(&self.protocol),
            held_worlds: held.len(),
            held_s: held.iter().map(|(_, s)| s).sum(),
        }
    }
}

/// The static name of a protocol written by [`ProtocolChoice::for_method`].
fn protocol_name(name: &str) -> &'static str {
    [ReplanProtocol::Full, ReplanProtocol::EventOnly]
        .into_iter()
        .map(|p| p.name())
        .find(|n| *n == name)
        .unwrap_or("unknown")
}

/// A requested method this build cannot run, left out of a comparison.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct SkippedMethod {
    /// Method name.
    pub name: String,
    /// Why it is missing and how to build it in.
    pub reason: String,
}

/// Splits `methods` into those this build runs (in order) and those it cannot (see
/// [`Method::unavailable`]), each named once.
pub fn available_methods(methods: &[Method]) -> (Vec<Method>, Vec<SkippedMethod>) {
    let mut run = Vec::new();
    let mut skipped: Vec<SkippedMethod> = Vec::new();
    for &m in methods {
        match m.unavailable() {
            None => run.push(m),
            Some(reason) if !skipped.iter().any(|s| s.name == m.name()) => {
                skipped.push(SkippedMethod {
                    name: m.name().to_string(),
                    reason: reason.to_string(),
                });
            }
            Some(_) => {}
        }
    }
    (run, skipped)
}

/// Why an experiment could not run.
#[derive(Debug, thiserror::Error)]
pub enum ExperimentError {
    /// A method's predictor could not be chosen or loaded (e.g. no GRU weights for Ours-G).
    #[error("{method}: {source}")]
    Predictor {
        /// The method's name.
        method: &'static str,
        /// Why.
        source: crate::predict::PredictError,
    },
    /// Building a planner or running it failed.
    #[error(transparent)]
    Online(#[from] crate::online::OnlineError),
    /// A scaled scene needs a robot of every type to copy.
    #[error("no robot of type {0} to copy")]
    NoRobotOfType(String),
    /// A scaled scene needs moving targets to copy.
    #[error("the base scene needs moving targets")]
    NoMovingTargets,
}

/// How a method predicts: a shipped predictor (with its stored calibration) or a plain one.
pub enum PredictorSetup {
    /// A shipped/selected predictor.
    Selected(crate::predict::shipped::Selected),
    /// A predictor calibrated at start-up.
    Plain(Box<dyn Predictor>),
}

/// Run options and predictor of `method` in a world with true trajectories `truth`.
pub fn configure(
    method: Method,
    scenario: &Scenario,
    compare: &CompareOptions,
    truth: &[Vec<Point2<f64>>],
) -> Result<(RunOptions, PredictorSetup), ExperimentError> {
    use crate::predict::shipped::select;
    let mut opts = compare.run.clone();
    opts.protocol = compare.protocol.for_method(method);
    opts.search = method.search();
    opts.use_regions = method.uses_regions();
    if method == Method::OursP10 {
        opts.periodic = Some(10.0);
    }
    let setup = match method {
        Method::Ntp | Method::Milp | Method::Bnb => PredictorSetup::Plain(Box::new(Frozen)),
        Method::Cs => PredictorSetup::Plain(Box::new(Oracle::new(truth.to_vec()))),
        Method::OursG => PredictorSetup::Selected(
            select(
                scenario,
                Some(PredictorChoice::Rnn(crate::predict::RnnKind::Gru)),
                compare.weights.as_deref(),
            )
            .map_err(|source| ExperimentError::Predictor {
                method: Method::OursG.name(),
                source,
            })?,
        ),
        Method::Ours | Method::Nu | Method::OursP10 => {
            let weights = compare.weights.as_deref();
            PredictorSetup::Selected(select(scenario, compare.predictor, weights).map_err(
                |source| ExperimentError::Predictor {
                    method: method.name(),
                    source,
                },
            )?)
        }
    };
    Ok((opts, setup))
}

/// An online planner for a configured method.
pub fn planner<'a>(
    scenario: &'a Scenario,
    backend: &'a dyn Backend,
    setup: PredictorSetup,
    opts: RunOptions,
) -> Result<OnlinePlanner<'a>, ExperimentError> {
    match setup {
        PredictorSetup::Selected(s) => OnlinePlanner::with_selected(scenario, backend, s, opts),
        PredictorSetup::Plain(p) => OnlinePlanner::with_predictor(scenario, backend, p, opts),
    }
    .map_err(ExperimentError::from)
}

/// The average makespan of the t = 0 plan `plan` of `pp` executed open loop in `SimWorld` on
/// the target paths `truth`, step by step, robots moving by `execution` ([`judge_plan`]);
/// None when the world's steps ran out before every subtask ended.
pub fn judge_t0_plan(
    scenario: &Scenario,
    pp: &crate::batch::PlanningProblem,
    plan: &[gpu_rollouts::Assignment],
    truth: &[Vec<Point2<f64>>],
    execution: gpu_rollouts::Execution,
) -> Option<f64> {
    let steps = truth.iter().map(Vec::len).max().unwrap_or(1);
    let mut world =
        SimWorld::with_truth(scenario, truth.to_vec(), Vec::new()).with_execution(execution);
    judge_plan(pp, plan, &mut world, scenario.params.dt, steps)
        .ok()
        .and_then(|judged| judged.average_makespan)
}

/// One method planned once at t = 0 and executed open-loop in sampled worlds.
#[derive(Debug, Clone)]
pub struct T0Outcome {
    /// The t = 0 problem (its subtask and group maps give the plan's meaning).
    pub problem: crate::batch::PlanningProblem,
    /// The t = 0 search.
    pub search: crate::mcts::SearchResult,
    /// Realised average makespan per world, in the order of the worlds given (None: skipped
    /// after `stop`; Some(None): the plan did not finish in that world).
    pub values: Vec<Option<Option<f64>>>,
}

/// Plans `method` once at t = 0 on `planning_world` (what the methods observe at t = 0, and
/// what CS's oracle knows) and judges the plan open loop in each of `truths`
/// ([`judge_t0_plan`]).
#[allow(clippy::too_many_arguments)]
pub fn t0_outcome(
    scenario: &Scenario,
    backend: &dyn Backend,
    method: Method,
    opts: &CompareOptions,
    planning_world: &[Vec<Point2<f64>>],
    truths: &[Vec<Vec<Point2<f64>>>],
    stop: &std::sync::atomic::AtomicBool,
    tick: &(dyn Fn() + Sync),
) -> Result<T0Outcome, ExperimentError> {
    use std::sync::atomic::Ordering;
    let (run_opts, setup) = configure(method, scenario, opts, planning_world)?;
    let execution = run_opts.execution;
    let mut link = SimWorld::with_truth(scenario, planning_world.to_vec(), Vec::new());
    let (pp, result) = planner(scenario, backend, setup, run_opts)?.initial_search(&mut link)?;
    let world_scene = opts.world.world_scene(scenario);
    let values = truths
        .par_iter()
        .map(|truth| {
            if stop.load(Ordering::Relaxed) {
                return None;
            }
            let v = judge_t0_plan(&world_scene, &pp, &result.best, truth, execution);
            tick();
            Some(v)
        })
        .collect();
    Ok(T0Outcome {
        problem: pp,
        search: result,
        values,
    })
}

/// The seed of sampled world `i` of a comparison with base seed `seed` (the base seed itself
/// is the planning world's).
pub fn world_seed(seed: u64, i: usize) -> u64 {
    seed + 1 + i as u64
}

/// The world trajectories of sample `i` of a comparison with base seed `seed`.
pub fn sample_world(
    scenario: &Scenario,
    seed: u64,
    i: usize,
    steps: usize,
) -> Vec<Vec<Point2<f64>>> {
    sample_shifted_world(scenario, WorldShift::NONE, seed, i, steps)
}

/// World `i` of a t = 0 comparison: [`sample_shifted_world`] conditioned on the planning
/// world `observed` at t = 0 (each target seen then starts where it was seen; what it does
/// next is drawn afresh), so that the plan is judged in worlds that continue what it was
/// planned on.
pub fn sample_world_after(
    scenario: &Scenario,
    shift: WorldShift,
    observed: &[Vec<Point2<f64>>],
    seed: u64,
    i: usize,
    steps: usize,
) -> Vec<Vec<Point2<f64>>> {
    crate::predict::trajectory::world_trajectories_after(
        &shift.world_scene(scenario),
        observed,
        world_seed(seed, i),
        steps,
        shift.speed,
    )
}

/// [`sample_world`] in a world shifted by `shift` (faster or noisier targets).
pub fn sample_shifted_world(
    scenario: &Scenario,
    shift: WorldShift,
    seed: u64,
    i: usize,
    steps: usize,
) -> Vec<Vec<Point2<f64>>> {
    crate::predict::trajectory::world_trajectories_with(
        &shift.world_scene(scenario),
        world_seed(seed, i),
        steps,
        shift.speed,
    )
}

/// Steps of the worlds of a comparison (the mission time plus the prediction horizon).
pub fn world_steps(scenario: &Scenario, run: &RunOptions) -> usize {
    (run.max_time / scenario.params.dt) as usize + scenario.horizon_steps() + 2
}

/// Runs the comparison; `tick` is called once per finished sample (for progress bars). Once
/// `stop` is set, samples not yet started are skipped (rows then report fewer `samples`) and
/// methods not yet started are left out.
pub fn compare(
    scenario: &Scenario,
    backend: &dyn Backend,
    opts: &CompareOptions,
    stop: &std::sync::atomic::AtomicBool,
    tick: &(dyn Fn() + Sync),
) -> Result<Vec<MethodStats>, ExperimentError> {
    Ok(compare_values(scenario, backend, opts, stop, tick)?
        .iter()
        .map(MethodValues::stats)
        .collect())
}

/// [`compare`] without the summary: every method's raw values over the worlds of
/// `opts.shard`.
pub fn compare_values(
    scenario: &Scenario,
    backend: &dyn Backend,
    opts: &CompareOptions,
    stop: &std::sync::atomic::AtomicBool,
    tick: &(dyn Fn() + Sync),
) -> Result<Vec<MethodValues>, ExperimentError> {
    use std::sync::atomic::Ordering;
    let steps = world_steps(scenario, &opts.run);
    let worlds: Vec<usize> = (0..opts.samples).filter(|&i| opts.shard.owns(i)).collect();
    let planning_world = crate::predict::world_trajectories(scenario, opts.seed, steps);
    let truths: Vec<Vec<Vec<Point2<f64>>>> = match opts.mode {
        Mode::T0 => worlds
            .iter()
            .map(|&i| {
                sample_world_after(scenario, opts.world, &planning_world, opts.seed, i, steps)
            })
            .collect(),
        Mode::Online => Vec::new(),
    };
    let mut rows = Vec::new();
    for &method in &opts.methods {
        if opts.mode == Mode::T0 && method.online_only() {
            continue;
        }
        if stop.load(Ordering::Relaxed) {
            break;
        }
        // The t = 0 plan (also gives the solution times in online mode).
        let protocol = opts.protocol.for_method(method).name();
        let planned = t0_outcome(
            scenario,
            backend,
            method,
            opts,
            &planning_world,
            &truths,
            stop,
            tick,
        )?;
        let result = planned.search;
        // Per world: None when skipped after `stop`, Some((None, _)) when incomplete, with
        // the seconds its robots were held.
        let values: Vec<Option<(Option<f64>, f64)>> = match opts.mode {
            Mode::T0 => planned
                .values
                .into_iter()
                .map(|v| v.map(|v| (v, 0.0)))
                .collect(),
            Mode::Online => worlds
                .par_iter()
                .map(|&i| {
                    if stop.load(Ordering::Relaxed) {
                        return Ok(None);
                    }
                    let seed = world_seed(opts.seed, i);
                    let out = online_sample(scenario, backend, method, opts, seed, steps);
                    tick();
                    out.map(Some)
                })
                .collect::<Result<Vec<_>, ExperimentError>>()?,
        };
        let held = worlds
            .iter()
            .zip(&values)
            .filter_map(|(&i, v)| v.filter(|(_, held)| *held > 0.0).map(|(_, held)| (i, held)))
            .collect();
        rows.push(MethodValues {
            name: method.name().to_string(),
            protocol: protocol.to_string(),
            first_solution_s: result.first_solution.as_secs_f64(),
            convergence_s: result.last_improvement.as_secs_f64(),
            values: worlds
                .iter()
                .zip(values)
                .filter_map(|(&i, v)| v.map(|(v, _)| (i, v)))
                .collect(),
            held,
        });
    }
    Ok(rows)
}

/// One online run of `method` in world `seed`: its average makespan (over the run's
/// objective units) if every subtask completed, and how long its robots were held after
/// planning failures (the loop holds and retries as a live bridge does; it never ends the
/// run, so one world's infeasible moment does not end the experiment).
pub fn online_sample(
    scenario: &Scenario,
    backend: &dyn Backend,
    method: Method,
    compare: &CompareOptions,
    seed: u64,
    steps: usize,
) -> Result<(Option<f64>, f64), ExperimentError> {
    let shift = compare.world;
    let world_scene = shift.world_scene(scenario);
    let world = SimWorld::with_speed_factor(&world_scene, seed, steps, Vec::new(), shift.speed);
    let (mut opts, setup) = configure(method, scenario, compare, world.truth())?;
    let mut world = world.with_execution(opts.execution);
    opts.on_planning_failure = crate::online::PlanningFailure::Hold;
    let objective = opts.objective;
    let report = planner(scenario, backend, setup, opts)?.run(&mut world, &mut |_| {})?;
    let value = match objective {
        crate::batch::Objective::Subtasks => report.average_makespan,
        crate::batch::Objective::Tasks => report.task_average_makespan,
    };
    let held = report.held.iter().map(|h| h.seconds).sum();
    Ok((
        (report.subtasks_completed == report.subtasks_total && report.trace_accepted)
            .then_some(value),
        held,
    ))
}

/// Search settings for experiment runs.
pub fn search_options(scenario: &Scenario, budget: f64, iterations: Option<usize>) -> RunOptions {
    let mut opts = RunOptions::for_scenario(scenario);
    opts.mcts.budget = Duration::from_secs_f64(budget);
    opts.mcts.max_iterations = iterations;
    opts
}

/// Time of the last improvement of η* by more than `threshold` (relative) in a search history;
/// the search is deemed converged from then on. Zero when the first solution was never beaten.
pub fn convergence_time(history: &[(Duration, f32)], threshold: f32) -> Duration {
    let mut last = Duration::ZERO;
    let mut best = f32::INFINITY;
    for &(t, eta) in history {
        if best.is_infinite() || eta < best * (1.0 - threshold) {
            last = t;
        }
        best = best.min(eta);
    }
    last
}

/// A scene-1-like scenario with `per_type` robots of each type, `tasks` tasks and `targets`
/// moving targets (Table II). Tasks are one monitor-and-film task per moving target and patrol
/// tasks over generated static regions for the rest, all released at t = 0.
pub fn scaled_scenario(
    base: &Scenario,
    per_type: usize,
    tasks: usize,
    targets: usize,
    seed: u64,
) -> Result<Scenario, ExperimentError> {
    let mut s = base.clone();
    s.name = format!("{}-x{per_type}-F{tasks}-M{targets}", base.name);
    s.rules.clear();
    s.events.clear();
    // Robots: `per_type` of each type, in rows at the positions of the base robots of that type.
    let mut robots = Vec::new();
    for (ti, ty) in base.robot_types.iter().enumerate() {
        let anchors: Vec<Point2<f64>> = base
            .robots
            .iter()
            .filter(|r| r.robot_type == ti)
            .map(|r| r.initial)
            .collect();
        let anchor = anchors
            .first()
            .copied()
            .ok_or_else(|| ExperimentError::NoRobotOfType(ty.name.clone()))?;
        for k in 0..per_type {
            let offset = nalgebra::Vector2::new((k % 4) as f64 * 12.0, (k / 4) as f64 * 12.0);
            let p = anchor + offset;
            robots.push(crate::scene::Robot {
                name: format!("{}{}", ty.name, k + 1),
                robot_type: ti,
                initial: p,
            });
        }
    }
    s.robots = robots;
    // Moving targets: the base animals, cycled and shifted.
    let animals: Vec<crate::scene::Target> = base
        .targets
        .iter()
        .filter(|t| !t.is_static())
        .cloned()
        .collect();
    if animals.is_empty() || targets == 0 {
        return Err(ExperimentError::NoMovingTargets);
    }
    let mut new_targets = Vec::new();
    for k in 0..targets {
        let mut t = animals[k % animals.len()].clone();
        let round = k / animals.len();
        if round > 0 {
            t.name = format!("{}{}", t.name, round + 1);
            let shift = nalgebra::Vector2::new(23.0 * round as f64, -31.0 * round as f64);
            for w in t.motion.nominal_points_mut() {
                *w = clamp_into(&s, *w + shift);
            }
        }
        t.appears_at = 0.0;
        new_targets.push(t);
    }
    // Static regions for patrol tasks, placed by a seeded generator outside obstacles.
    let patrols = tasks.saturating_sub(targets);
    let mut state = seed.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1);
    let mut next = || {
        state = state
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    for k in 0..patrols {
        let p = loop {
            let size = s.workspace.max - s.workspace.min;
            let (w, h) = (size.x, size.y);
            let p = s.workspace.min
                + nalgebra::Vector2::new(0.05 * w + 0.9 * w * next(), 0.05 * h + 0.9 * h * next());
            if !s
                .obstacles
                .iter()
                .any(|o| crate::geometry::point_in_polygon(&p, &o.polygon))
            {
                break p;
            }
        };
        new_targets.push(crate::scene::Target {
            name: format!("s{}", k + 1),
            kind: "region".into(),
            mobility: crate::scene::Mobility::Ground,
            motion: crate::scene::Motion::Static { position: p },
            appears_at: 0.0,
        });
    }
    s.tasks = new_targets
        .iter()
        .take(targets.min(tasks))
        .map(|t| crate::scene::TaskSpec {
            name: format!("mf-{}", t.name),
            formula: format!("F (monitor_{0} & !film_{0} & F film_{0})", t.name),
            release: 0.0,
            priority: 1.0,
        })
        .chain((0..patrols).map(|k| crate::scene::TaskSpec {
            name: format!("p-s{}", k + 1),
            formula: format!("F patrol_s{}", k + 1),
            release: 0.0,
            priority: 1.0,
        }))
        .collect();
    s.targets = new_targets;
    Ok(s)
}

fn clamp_into(s: &Scenario, p: Point2<f64>) -> Point2<f64> {
    Point2::new(
        p.x.clamp(s.workspace.min.x, s.workspace.max.x),
        p.y.clamp(s.workspace.min.y, s.workspace.max.y),
    )
}

/// One row of Table II.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct ScaleRow {
    /// Robots per type (Gf, Gs, U).
    pub per_type: usize,
    /// Tasks F.
    pub tasks: usize,
    /// Moving targets M.
    pub targets: usize,
    /// Subtasks in the poset.
    pub subtasks: usize,
    /// Time to the first solution, s.
    pub first_solution_s: f64,
    /// Time of the last improvement of η* by more than 0.5 %, s.
    pub convergence_s: f64,
    /// Final η*, s.
    pub eta: f64,
    /// Tree nodes explored.
    pub nodes: usize,
}

/// The t = 0 problem of scene `base` scaled as [`scaled_scenario`] says, forecast by constant
/// velocity (Table II's configurations).
pub fn scaled_problem(
    base: &Scenario,
    per_type: usize,
    tasks: usize,
    targets: usize,
    run: &RunOptions,
) -> Result<crate::batch::PlanningProblem, ExperimentError> {
    let scenario = scaled_scenario(base, per_type, tasks, targets, run.mcts.seed)?;
    let mut link = SimWorld::new(
        &scenario,
        scenario.params.seed,
        scenario.horizon_steps() + 1,
        Vec::new(),
    );
    let mut planner = OnlinePlanner::with_predictor(
        &scenario,
        &gpu_rollouts::CpuBackend,
        Box::new(crate::predict::ConstantVelocity::default()),
        run.clone(),
    )?;
    Ok(planner.initial_problem(&mut link)?)
}

/// Plans once at t = 0 on a scaled scene and reports the solution times.
pub fn scale_point(
    base: &Scenario,
    backend: &dyn Backend,
    per_type: usize,
    tasks: usize,
    targets: usize,
    run: &RunOptions,
) -> Result<ScaleRow, ExperimentError> {
    let pp = scaled_problem(base, per_type, tasks, targets, run)?;
    let result = crate::baselines::search(run.search, &pp.problem, &pp.vstar, backend, &run.mcts)
        .map_err(crate::online::OnlineError::from)?;
    Ok(ScaleRow {
        per_type,
        tasks,
        targets,
        subtasks: pp.subtask_ids.len(),
        first_solution_s: result.first_solution.as_secs_f64(),
        convergence_s: convergence_time(&result.history, 0.005).as_secs_f64(),
        eta: result.eta as f64,
        nodes: result.nodes,
    })
}

/// One curve of Fig. 3: η* over search time for a random factor ε and ζ filtering on or off.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ConvergenceCurve {
    /// Random factor ε.
    pub epsilon: f64,
    /// Whether children were filtered by ζ.
    pub zeta: bool,
    /// (time s, η*) at every improvement.
    pub points: Vec<(f64, f64)>,
    /// Tree nodes explored within the budget.
    pub nodes: usize,
    /// Convergence time (last improvement by more than 0.5 %), s.
    pub convergence_s: f64,
}

/// Runs the t = 0 search for every (ε, ζ) pair.
pub fn convergence(
    scenario: &Scenario,
    backend: &dyn Backend,
    run: &RunOptions,
    epsilons: &[f64],
) -> Result<Vec<ConvergenceCurve>, ExperimentError> {
    let mut curves = Vec::new();
    for &zeta in &[true, false] {
        for &epsilon in epsilons {
            let mut s = scenario.clone();
            s.params.epsilon = epsilon;
            let mut opts = run.clone();
            opts.mcts.zeta_filter = zeta;
            let mut link = SimWorld::new(&s, s.params.seed, s.horizon_steps() + 1, Vec::new());
            let mut planner = OnlinePlanner::with_predictor(
                &s,
                backend,
                Box::new(crate::predict::ConstantVelocity::default()),
                opts,
            )?;
            let (_, result) = planner.initial_search(&mut link)?;
            curves.push(ConvergenceCurve {
                epsilon,
                zeta,
                points: result
                    .history
                    .iter()
                    .map(|(t, e)| (t.as_secs_f64(), *e as f64))
                    .collect(),
                nodes: result.nodes,
                convergence_s: convergence_time(&result.history, 0.005).as_secs_f64(),
            });
        }
    }
    Ok(curves)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mean_and_variance_of_known_samples() {
        let (m, v) = mean_variance(&[2.0, 4.0, 4.0, 4.0, 5.0, 5.0, 7.0, 9.0]);
        assert!((m - 5.0).abs() < 1e-12);
        // Σ(x − 5)² = 32, n − 1 = 7.
        assert!((v - 32.0 / 7.0).abs() < 1e-12);
        assert_eq!(mean_variance(&[3.0]), (3.0, 0.0));
        assert!(mean_variance(&[]).0.is_nan());
    }

    #[test]
    fn convergence_ignores_improvements_below_the_threshold() {
        let s = Duration::from_secs;
        let h = [(s(1), 100.0), (s(2), 90.0), (s(3), 89.9), (s(4), 89.8)];
        assert_eq!(convergence_time(&h, 0.005), s(2));
        assert_eq!(convergence_time(&h, 0.0), s(4));
        assert_eq!(convergence_time(&[], 0.005), Duration::ZERO);
    }

    #[test]
    fn only_milp_can_be_unavailable_and_only_without_the_feature() {
        let asked = [Method::Ours, Method::Milp, Method::Bnb, Method::Milp];
        let (run, skipped) = available_methods(&asked);
        if cfg!(feature = "milp") {
            assert_eq!(run, asked);
            assert!(skipped.is_empty());
        } else {
            assert_eq!(run, [Method::Ours, Method::Bnb]);
            assert_eq!(skipped.len(), 1, "MILP is named once: {skipped:?}");
            assert_eq!(skipped[0].name, "MILP");
            assert!(skipped[0].reason.contains("--features milp"), "{skipped:?}");
        }
        for m in Method::ALL {
            assert_eq!(
                m.unavailable().is_some(),
                m == Method::Milp && !cfg!(feature = "milp")
            );
        }
    }
}
