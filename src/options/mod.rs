//! Argument types shared by the commands and how they resolve against a scene: one
//! definition, one meaning. [`PlannerArgs`] are the planner overrides of every planning
//! command (`plan`, `run`, the bridges, `compare`, `bench quality`); [`SearchArgs`] add the
//! scene, seed, budget and backend of the commands that run the online loop. What they
//! resolve to is recorded with every run ([`recorded::RunConfig`]), so a replay never needs
//! the command line again.

pub(crate) mod recorded;

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context, Result, anyhow, bail};
use gpu_rollouts::{Backend, CpuBackend};
use planner::batch::Objective;
use planner::online::{ReplanProtocol, RunOptions, Sampling};
use planner::predict::RegionRule;
use planner::scene::Scenario;

/// Overrides of the scene's planner parameters (each flag wins over the scene file). The
/// number of samples z is not here: `compare`'s `--samples` counts worlds, so each command
/// names z itself (`--samples` on `plan`/`run`, `--z` on `compare`).
#[derive(clap::Args, Clone, Debug, Default)]
pub(crate) struct PlannerArgs {
    /// Rollout random factor ε (overrides the scene's).
    #[arg(long)]
    pub epsilon: Option<f64>,
    /// CP failure probability δ (overrides the scene's).
    #[arg(long)]
    pub delta: Option<f64>,
    /// UCT exploration factor Q (overrides the scene's).
    #[arg(long)]
    pub exploration: Option<f64>,
    /// CVaR risk level α (overrides the scene's).
    #[arg(long)]
    pub alpha: Option<f64>,
    /// Replanning trigger ratio γ (overrides the scene's).
    #[arg(long)]
    pub gamma: Option<f64>,
    /// Sensing radius, m (overrides the scene's): an executed plan's robot pursues its target
    /// once within this distance on a straight leg to the rendezvous (0: at the rendezvous).
    #[arg(long)]
    pub sensing_radius: Option<f64>,
    /// Disable the ζ filter (simulate every child).
    #[arg(long)]
    pub no_zeta: bool,
    /// Give every partial assignment its own search node, even when another one schedules
    /// alike (the search as first written; by default such transpositions share a node).
    #[arg(long)]
    pub no_transpositions: bool,
    /// Search with the tree alone: no polish of the incumbent plan (by default the search
    /// also tries the incumbent's neighbours, one robot swapped in one group or one subtask
    /// moved in the order, and adopts a better one).
    #[arg(long)]
    pub no_polish: bool,
    /// Polish without kicks: when a descent ends at a local optimum, start the next one only
    /// from the tree's best plans (by default every other start is the incumbent changed by
    /// a few random moves drawn from the seed).
    #[arg(long)]
    pub no_kicks: bool,
    /// Conformal region rule: `normalized` (one score over the horizon, the default) or
    /// `union-bound` (the paper's eq. (5): δ/H per step).
    #[arg(long, default_value = "normalized", value_parser = ["normalized", "union-bound"])]
    pub region_rule: String,
    /// Adaptive conformal regions (ACI) with this step γ, e.g. 0.05: each moving target's
    /// failure level follows its realised coverage during the run. Off: fixed regions at δ.
    #[arg(long, value_name = "GAMMA")]
    pub adaptive_cp: Option<f64>,
    /// How robots reach moving targets, in Eval's sampled worlds and in the simulated worlds
    /// alike: `pursuit` (every step toward where the target is seen: the paper's perfect
    /// observations), `intercept` (meet the actual target as if its future were known) or
    /// `rendezvous` (head for the forecast's meeting point, then meet the actual target; the
    /// simulated world, whose commands carry no meeting point, moves robots by pursuit).
    #[arg(long, default_value = "pursuit", value_parser = ["pursuit", "intercept", "rendezvous"])]
    pub execution: String,
    /// How Eval's sampled worlds deviate from a target's forecast: `residual` (the
    /// predictor's own error paths on calibration trajectories that stayed inside the region)
    /// or `disc` (one offset in the region per sample, scaled by the radius at every step).
    #[arg(long, default_value = "residual", value_parser = ["residual", "disc"])]
    pub sampling: String,
    /// What the makespan the planner minimises averages over: `subtasks` (each subtask's end)
    /// or `tasks` (each task's completion, the last end of its subtasks: the paper's T̄).
    #[arg(long, default_value = "subtasks", value_parser = ["subtasks", "tasks"])]
    pub objective: String,
    /// How the search's rollouts complete a partial plan: `earliest` (with probability 1 − ε
    /// the ready subtask and group that start earliest, greedy list scheduling) or `uniform`
    /// (the next subtask uniformly among the ready ones, then its group ε-greedily).
    #[arg(long, default_value = "earliest", value_parser = ["earliest", "uniform"])]
    pub rollout: String,
}

impl PlannerArgs {
    /// Writes the scene-level overrides into `scenario.params` and validates them.
    pub(crate) fn apply_to_scene(&self, scenario: &mut Scenario) -> Result<()> {
        if let Some(e) = self.epsilon {
            scenario.params.epsilon = e;
        }
        let p = &mut scenario.params;
        for (value, slot) in [
            (self.delta, &mut p.delta),
            (self.exploration, &mut p.exploration),
            (self.alpha, &mut p.alpha),
            (self.gamma, &mut p.gamma),
            (self.sensing_radius, &mut p.sensing_radius),
        ] {
            if let Some(v) = value {
                *slot = v;
            }
        }
        planner::scene::validate_params(&scenario.params)
            .map_err(|(field, why)| anyhow!("--{field}: {why}"))
    }

    /// Writes the run-level overrides (ζ filter, region rule, ACI) into `opts`.
    pub(crate) fn apply_to_options(&self, opts: &mut RunOptions) -> Result<()> {
        opts.mcts.zeta_filter = !self.no_zeta;
        opts.mcts.transpositions = !self.no_transpositions;
        opts.mcts.polish = !self.no_polish;
        opts.mcts.polish_kicks = !self.no_kicks;
        opts.region_rule = region_rule(&self.region_rule)?;
        opts.execution = gpu_rollouts::Execution::parse(&self.execution).ok_or_else(|| {
            anyhow!(
                "--execution {}: expected pursuit, intercept or rendezvous",
                self.execution
            )
        })?;
        opts.sampling = Sampling::parse(&self.sampling)
            .ok_or_else(|| anyhow!("--sampling {}: expected residual or disc", self.sampling))?;
        opts.objective = Objective::parse(&self.objective)
            .ok_or_else(|| anyhow!("--objective {}: expected subtasks or tasks", self.objective))?;
        opts.rollout = rollout_order(&self.rollout)?;
        if let Some(gamma) = self.adaptive_cp {
            if !(gamma > 0.0 && gamma < 1.0) {
                bail!("--adaptive-cp {gamma}: the ACI step γ must lie in (0, 1), e.g. 0.05");
            }
            opts.adaptive = Some(gamma);
        }
        Ok(())
    }
}

/// Parses a `--region-rule` value.
pub(crate) fn region_rule(name: &str) -> Result<RegionRule> {
    match name {
        "normalized" => Ok(RegionRule::Normalized),
        "union-bound" => Ok(RegionRule::UnionBound),
        other => bail!("--region-rule {other}: expected `normalized` or `union-bound`"),
    }
}

/// Parses a `--rollout` value (of the planning commands, `scale` and the benchmarks).
pub(crate) fn rollout_order(name: &str) -> Result<gpu_rollouts::RolloutOrder> {
    gpu_rollouts::RolloutOrder::parse(name)
        .ok_or_else(|| anyhow!("--rollout {name}: expected earliest or uniform"))
}

/// Parses a `--protocol` value of `plan`, `run` and the bridges.
pub(crate) fn protocol(name: &str) -> Result<ReplanProtocol> {
    ReplanProtocol::parse(name)
        .ok_or_else(|| anyhow!("--protocol {name}: expected `full` or `event-only`"))
}

/// `--foxglove [ADDR]` of `run` and the bridges: serve the run live to Foxglove.
#[derive(clap::Args, Clone, Debug, Default)]
pub(crate) struct LiveViewArgs {
    /// Serve the run live over the Foxglove WebSocket protocol (the channels of run.mcap) on
    /// ADDR: HOST, HOST:PORT or :PORT (default 127.0.0.1:8765; port 0 picks a free one). Open
    /// it in Foxglove with "Open connection".
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = "127.0.0.1:8765")]
    pub foxglove: Option<String>,
}

/// Search options shared by `plan`, `run` and the bridges.
#[derive(clap::Args, Clone, Debug)]
pub(crate) struct SearchArgs {
    /// Scene name or TOML file.
    #[arg(long, default_value = "scene-1")]
    pub scene: String,
    /// Random seed (overrides the scene's).
    #[arg(long)]
    pub seed: Option<u64>,
    /// CP-MCTS time budget per search, seconds (overrides the scene's t_b).
    #[arg(long)]
    pub budget: Option<f64>,
    /// Iterations per search; the search stops at the budget or here, whichever is first.
    /// With a cap the plan does not depend on machine speed. 0 = time budget only.
    #[arg(long, default_value_t = 200)]
    pub iterations: usize,
    /// Plans per rollout batch of the search, leaves up to as many (default: the backend's, 1
    /// on the CPU, 64 on lavapipe, 4096 on a GPU; see `MctsParams::fill_batches`). The same
    /// seed, --iterations and --leaf-batch give the same plan on every backend.
    #[arg(long, value_name = "N")]
    pub leaf_batch: Option<usize>,
    /// Number of sampled target trajectories z (overrides the scene's).
    #[arg(long)]
    pub samples: Option<u32>,
    #[command(flatten)]
    pub planner: PlannerArgs,
    /// When to replan besides new tasks, failures and first sightings: `full` (Alg. 2, also
    /// when the plan's metric degrades past (1+γ)·η*) or `event-only` (only those events).
    #[arg(long, default_value = "full", value_parser = ["full", "event-only"])]
    pub protocol: String,
    /// Rollout backend.
    #[arg(long, default_value = "cpu", value_parser = ["cpu", "gpu", "auto"])]
    pub backend: String,
    /// Target predictor (default: lstm: shipped for the embedded scenes, else trained once for
    /// the scene and cached).
    #[arg(long, value_parser = ["lstm", "gru", "cv"])]
    pub predictor: Option<String>,
    /// Load the predictor's weights from this directory (`<dir>/<scene>/<kind>.safetensors`,
    /// as `predict train --out` writes them) instead of the shipped or cached ones.
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

impl SearchArgs {
    /// The arguments of `--scene SCENE` with every other flag at its default.
    pub(crate) fn defaults(scene: &str) -> SearchArgs {
        #[derive(clap::Parser)]
        struct Only {
            #[command(flatten)]
            search: SearchArgs,
        }
        <Only as clap::Parser>::try_parse_from(["defaults", "--scene", scene])
            .expect("the defaults always parse")
            .search
    }

    /// Writes the overrides into `scenario.params` and resolves the run options (paper
    /// defaults for the scene, then every flag given).
    pub(crate) fn resolve(&self, scenario: &mut Scenario) -> Result<RunOptions> {
        if let Some(seed) = self.seed {
            scenario.params.seed = seed;
        }
        if let Some(b) = self.budget {
            scenario.params.budget = b;
        }
        if let Some(z) = self.samples {
            scenario.params.samples = z;
        }
        self.planner.apply_to_scene(scenario)?;
        let mut opts = RunOptions::for_scenario(scenario);
        opts.mcts.budget = Duration::from_secs_f64(scenario.params.budget);
        opts.mcts.max_iterations = (self.iterations > 0).then_some(self.iterations);
        if self.leaf_batch == Some(0) {
            bail!("--leaf-batch must be at least 1");
        }
        opts.mcts.leaf_batch = self.leaf_batch;
        self.planner.apply_to_options(&mut opts)?;
        opts.protocol = protocol(&self.protocol)?;
        Ok(opts)
    }
}

/// Loads a scene by embedded name or TOML file.
pub(crate) fn load_scene(name: &str) -> Result<Scenario> {
    Ok(Scenario::load(name)?)
}

/// The TOML text of the scene `name` (embedded or a file), as recorded with a run.
pub(crate) fn scene_source(name: &str) -> Result<String> {
    match planner::scene::builtin_source(name) {
        Some(text) => Ok(text.to_string()),
        None => std::fs::read_to_string(name)
            .with_context(|| format!("cannot re-read the scene file {name}")),
    }
}

/// The rollout backend `cpu|gpu|auto`, overridden by UMBRELLA_BACKEND; a missing GPU falls
/// back to the CPU with a warning.
pub(crate) fn backend(name: &str) -> Box<dyn Backend> {
    match gpu_rollouts::select_backend(name) {
        Ok(selected) => {
            if let Some(note) = selected.note {
                eprintln!("{note}");
            }
            selected.backend
        }
        Err(e) => {
            eprintln!("warning: {e}; using the CPU backend");
            Box::new(CpuBackend)
        }
    }
}

/// Parses `--fail ROBOT@TIME` specs into (robot index, time).
pub(crate) fn parse_failures(scenario: &Scenario, specs: &[String]) -> Result<Vec<(usize, f64)>> {
    specs
        .iter()
        .map(|s| {
            let (robot, at) = s
                .split_once('@')
                .ok_or_else(|| anyhow!("--fail {s}: expected ROBOT@TIME, e.g. Gf2@40"))?;
            let n = scenario
                .robot_index(robot)
                .ok_or_else(|| anyhow!("--fail {s}: no robot named `{robot}`"))?;
            let t: f64 = at
                .parse()
                .with_context(|| format!("--fail {s}: bad time `{at}`"))?;
            Ok((n, t))
        })
        .collect()
}

/// Parses `--priority TASK=WEIGHT` specs (repeatable) into (task, weight).
pub(crate) fn parse_priorities(specs: &[String]) -> Result<Vec<(String, f64)>> {
    specs
        .iter()
        .map(|s| {
            let (task, w) = s
                .split_once('=')
                .ok_or_else(|| anyhow!("--priority {s}: expected TASK=WEIGHT, e.g. mf-a=0.3"))?;
            let w: f64 = w
                .parse()
                .with_context(|| format!("--priority {s}: bad weight"))?;
            Ok((task.to_string(), w))
        })
        .collect()
}

/// Sets task and rule priorities; returns whether any was given (the run then optimises the
/// weighted makespan).
pub(crate) fn apply_priorities(
    scenario: &mut Scenario,
    priorities: &[(String, f64)],
) -> Result<bool> {
    for (task, w) in priorities {
        if !(*w > 0.0) {
            bail!("--priority {task}={w}: the weight must be positive");
        }
        let mut found = false;
        for t in scenario.tasks.iter_mut().filter(|t| &t.name == task) {
            t.priority = *w;
            found = true;
        }
        for r in scenario.rules.iter_mut().filter(|r| &r.name == task) {
            r.priority = *w;
            found = true;
        }
        if !found {
            bail!("--priority {task}={w}: no task or rule named `{task}`");
        }
    }
    Ok(!priorities.is_empty())
}

/// The topic map of a bag replay or import: the file given, else every robot and moving
/// target on /vrpn_client_node/<name>/pose.
pub(crate) fn topic_map(
    map: Option<&Path>,
    scenario: &Scenario,
) -> Result<ros1_bridge::mapping::TopicMap> {
    use ros1_bridge::mapping::{Convention, TopicMap};
    Ok(match map {
        Some(p) => {
            let text = std::fs::read_to_string(p)
                .with_context(|| format!("cannot read the topic map {}", p.display()))?;
            TopicMap::from_toml_str(&text, &p.display().to_string(), scenario, Convention::Vrpn)?
        }
        None => TopicMap::default_for(scenario, Convention::Vrpn),
    })
}

/// Whether two paths name the same existing file (an output that would overwrite its input).
pub(crate) fn same_file(a: &Path, b: &Path) -> bool {
    match (a.canonicalize(), b.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    }
}

/// Options of `umbrella merge`.
#[derive(clap::Args)]
pub(crate) struct MergeArgs {
    /// The parts written by `compare`, `scale` or `bench quality` with `--shard K/N
    /// --partial FILE`, one per K, in any order.
    #[arg(required = true)]
    pub(crate) parts: Vec<PathBuf>,
    /// Print JSON.
    #[arg(long)]
    pub(crate) json: bool,
    /// `bench quality` parts: where quality.json and quality.svg go.
    #[arg(long, default_value = "out/quality")]
    pub(crate) out: PathBuf,
}

/// `--world-speed` and `--world-noise` of `compare` and `bench quality`: sampled worlds that
/// depart from the motion models the predictors were trained and calibrated on.
#[derive(clap::Args, Debug, Clone)]
pub(crate) struct WorldShiftArgs {
    /// Multiply every target speed drawn in the sampled worlds by this factor (the predictors
    /// and their regions still assume the scene's models), e.g. 1.5.
    #[arg(long, default_value_t = 1.0)]
    pub world_speed: f64,
    /// Multiply every target's waypoint noise in the sampled worlds by this factor, e.g. 3.
    #[arg(long, default_value_t = 1.0)]
    pub world_noise: f64,
}

impl WorldShiftArgs {
    /// The shift, with each factor checked (finite and positive; noise may be 0).
    pub(crate) fn resolve(&self) -> Result<planner::experiments::WorldShift> {
        if !(self.world_speed > 0.0 && self.world_speed.is_finite()) {
            bail!(
                "--world-speed {}: expected a positive, finite factor",
                self.world_speed
            );
        }
        if !(self.world_noise >= 0.0 && self.world_noise.is_finite()) {
            bail!(
                "--world-noise {}: expected a non-negative, finite factor",
                self.world_noise
            );
        }
        Ok(planner::experiments::WorldShift {
            speed: self.world_speed,
            noise: self.world_noise,
        })
    }
}
