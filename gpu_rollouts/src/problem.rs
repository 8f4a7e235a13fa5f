//! The flat, GPU-friendly description of one planning problem and of the plans to roll out.
//!
//! Everything is `f32` and index-based so that the CPU reference and the compute shaders read
//! the same numbers. The planner builds a [`Problem`] once per search (robots, subtasks,
//! feasible groups, predicted target paths, CP radii, obstacles, sample offsets) and then sends
//! many [`PlanRequest`]s against it.

use serde::Serialize;

use crate::obstacle_map::ObstacleMap;

/// Most subtasks one problem may hold (precedence and exclusion are 64-bit masks).
pub const MAX_SUBTASKS: usize = 64;
/// Most robots one problem may hold (the kernels keep per-robot state in arrays of this size).
pub const MAX_ROBOTS: usize = 256;

/// [`Problem::sample_residuals`] entry of a sample without a residual path.
pub const NO_RESIDUAL: u32 = u32::MAX;

/// A robot's state at the planning time.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RobotState {
    /// Maximum speed, m/s.
    pub speed: f32,
    /// Ground robots travel around obstacles; aerial robots fly straight.
    pub ground: bool,
    /// Position when it becomes free.
    pub position: [f32; 2],
    /// Time at which it is free to leave (≥ the problem's `t0`).
    pub free_at: f32,
}

/// One subtask to be assigned.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SubtaskSpec {
    /// Index of its target.
    pub target: u32,
    /// Duration ρ of its collaboration, s.
    pub duration: f32,
    /// Weight in the (weighted) average makespan.
    pub weight: f32,
    /// It cannot start before this time (release, exclusion with work in progress).
    pub earliest_start: f32,
    /// Bitset of subtasks that must start before this one starts (≼).
    pub predecessors: u64,
    /// Bitset of subtasks that must not overlap this one in time (≠).
    pub exclusive: u64,
    /// First feasible group of this subtask in [`Problem::groups`].
    pub group_start: u32,
    /// Number of feasible groups.
    pub group_count: u32,
}

/// One task of the per-task objective (the paper's T̄): it is complete when the last of its
/// subtasks ends.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TaskTerm {
    /// Weight in the (weighted) average over tasks.
    pub weight: f32,
    /// The task is not complete before this time (the end of its subtasks already in progress;
    /// `t0` when none).
    pub floor: f32,
    /// Bitset of its subtasks in this problem.
    pub subtasks: u64,
}

/// A target's predicted motion: `steps` positions and CP radii at `t0 + h·dt`, h = 0..steps.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TargetTrack {
    /// Predicted positions Ŷ, one per step.
    pub path: Vec<[f32; 2]>,
    /// CP radii G, one per step (finite; the planner clamps +∞).
    pub radius: Vec<f32>,
    /// Upper bound on the speed of any sampled trajectory of this target, m/s.
    pub max_speed: f32,
}

impl TargetTrack {
    /// A path known exactly (a true path, not a forecast): no region, and the fastest speed
    /// between its steps `dt` apart as the bound.
    pub fn known(path: Vec<[f32; 2]>, dt: f32) -> TargetTrack {
        let max_speed = path
            .windows(2)
            .map(|w| crate::obstacle_map::distance(w[0], w[1]) / dt)
            .fold(0.0, f32::max);
        TargetTrack {
            radius: vec![0.0; path.len()],
            path,
            max_speed,
        }
    }
}

/// How robots reach their targets when a plan is executed: in every sampled world of Eval,
/// and in the open-loop execution of a plan in a true world (one model for both, so that under
/// a perfect predictor a plan's Eval value is its realised makespan).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Execution {
    /// A robot knows only the forecast until it meets the target: it heads for the rendezvous
    /// its plan predicts (where the forecast puts the target at the forecast interception
    /// time), and from there intercepts the actual target. Prediction error costs travel.
    #[default]
    Rendezvous,
    /// A robot intercepts the actual (sampled or true) target path optimally from where it is,
    /// as if it knew that path's future: prediction error never costs travel (the model
    /// before 2026-12).
    Intercept,
    /// A robot pursues the actual target as it is observed (the paper's assumption: perfect
    /// observations, continuously available): every step it moves at full speed toward where
    /// the target is at the start of the step, around obstacles on the ground, and it has
    /// arrived at the first step at which it is within proximity ([`crate::sim::pursuit_step`]).
    /// What a simulated or live world does with a `GoTo` command.
    Pursuit,
}

impl Execution {
    /// The name used in scene files and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Execution::Rendezvous => "rendezvous",
            Execution::Intercept => "intercept",
            Execution::Pursuit => "pursuit",
        }
    }

    /// Parses [`Execution::name`].
    pub fn parse(name: &str) -> Option<Execution> {
        [
            Execution::Rendezvous,
            Execution::Intercept,
            Execution::Pursuit,
        ]
        .into_iter()
        .find(|e| e.name() == name)
    }
}

/// How the rollout picks the next subtask of a partial plan (Alg. 1's "Simulation": the next
/// subtask "as in Expansion", its group at random with probability ε, else greedily).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RolloutOrder {
    /// The next subtask uniformly among the ready ones; its group uniformly with probability
    /// ε, else the one that starts it earliest (the rollout before 2026-12).
    #[default]
    Uniform,
    /// With probability ε a ready subtask and one of its groups uniformly at random; else the
    /// ready subtask and group that start earliest on the predicted paths (greedy list
    /// scheduling; ties go to the lower subtask, then the first group).
    Earliest,
}

impl RolloutOrder {
    /// The name used on the command line.
    pub fn name(self) -> &'static str {
        match self {
            RolloutOrder::Uniform => "uniform",
            RolloutOrder::Earliest => "earliest",
        }
    }

    /// Parses [`RolloutOrder::name`].
    pub fn parse(name: &str) -> Option<RolloutOrder> {
        [RolloutOrder::Uniform, RolloutOrder::Earliest]
            .into_iter()
            .find(|o| o.name() == name)
    }
}

/// One planning problem.
#[derive(Debug, Clone, Serialize)]
pub struct Problem {
    /// Planning time, s.
    pub t0: f32,
    /// Step of target tracks, s.
    pub dt: f32,
    /// A robot is at a target within this distance, m.
    pub proximity: f32,
    /// Robots.
    pub robots: Vec<RobotState>,
    /// Subtasks.
    pub subtasks: Vec<SubtaskSpec>,
    /// Feasible robot groups, grouped per subtask: each the indices of its robots, ascending.
    pub groups: Vec<Vec<u32>>,
    /// Target tracks (all with the same number of steps).
    pub targets: Vec<TargetTrack>,
    /// Obstacles for ground travel.
    pub obstacles: ObstacleMap,
    /// Sample offsets in units of the CP radius, `samples × targets`, row-major by sample.
    /// Sample `s` of target `m` at step `h` is `path[h] + radius[h] · offset[s][m]` (plus its
    /// residual path, below); offsets lie in the unit disc (uniform), and the same offsets
    /// serve every plan (common random numbers).
    pub sample_offsets: Vec<[f32; 2]>,
    /// Residual sample paths: per-step deviations from the forecast, each [`Problem::steps`]
    /// long (step 0 is now, so its deviation is zero), drawn from the predictor's calibration
    /// errors. Empty when every sample is a disc offset.
    pub residual_paths: Vec<Vec<[f32; 2]>>,
    /// Per sample and target (row-major by sample, like `sample_offsets`): the index of the
    /// residual path added to that sample, or [`NO_RESIDUAL`]. Empty: none anywhere.
    pub sample_residuals: Vec<u32>,
    /// The objective's tasks: when not empty, a schedule's value is the weighted average over
    /// these tasks of their completion (`max(floor, ends of their subtasks) − t0`); empty, the
    /// weighted average over subtasks of `end − t0`.
    pub tasks: Vec<TaskTerm>,
    /// Number of samples z.
    pub samples: u32,
    /// CVaR risk level α.
    pub alpha: f32,
    /// Rollout random factor ε.
    pub epsilon: f32,
    /// How the rollout picks the next subtask.
    pub rollout: RolloutOrder,
    /// How robots reach their targets in sampled worlds.
    pub execution: Execution,
    /// Under [`Execution::Rendezvous`], a robot on a straight leg to its rendezvous pursues
    /// the actual target once within this distance of it, m (0: only at the rendezvous).
    pub sensing_radius: f32,
    /// The forecast a plan's rendezvous points come from, when `targets` holds something else
    /// (the true paths of an open-loop execution; CPU only). None: `targets` is the forecast.
    pub plan_tracks: Option<Vec<TargetTrack>>,
}

/// One assignment step: subtask `subtask` to the group `group` (an index into `Problem::groups`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
pub struct Assignment {
    /// Subtask index.
    pub subtask: u16,
    /// Group index into [`Problem::groups`].
    pub group: u32,
}

/// A partial plan to complete and evaluate.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct PlanRequest {
    /// Assigned steps in order (each robot executes its subtasks in this order).
    pub assigned: Vec<Assignment>,
    /// Seed of this plan's rollout randomness.
    pub seed: u32,
}

/// A problem that violates the format's invariants.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ProblemError {
    /// Too many subtasks or robots for the bitsets.
    #[error("{what}: {count} exceeds the limit of {limit}")]
    TooLarge {
        /// What overflowed.
        what: &'static str,
        /// How many there are.
        count: usize,
        /// The limit.
        limit: usize,
    },
    /// An index or size is inconsistent.
    #[error("inconsistent problem: {0}")]
    Inconsistent(String),
    /// A subtask has no feasible group.
    #[error("subtask {0} has no feasible robot group")]
    NoGroup(usize),
    /// A plan request is malformed.
    #[error("plan {plan}: {message}")]
    BadPlan {
        /// Index of the plan in the batch.
        plan: usize,
        /// What is wrong.
        message: String,
    },
}

/// The [`Problem::groups`] entry of a group of `robots` (indices, in any order, repeats
/// allowed): ascending, each once.
pub fn group_of(robots: impl IntoIterator<Item = usize>) -> Vec<u32> {
    let mut members: Vec<u32> = robots.into_iter().map(|n| n as u32).collect();
    members.sort_unstable();
    members.dedup();
    members
}

impl Problem {
    /// Number of steps in every target track.
    pub fn steps(&self) -> usize {
        self.targets.first().map_or(0, |t| t.path.len())
    }

    /// Sample `s` of target `m`: its disc offset and residual path.
    pub fn sample(&self, s: usize, m: usize) -> Sample<'_> {
        let i = s * self.targets.len() + m;
        let residual = match self.sample_residuals.get(i) {
            Some(&r) if r != NO_RESIDUAL => Some(self.residual_paths[r as usize].as_slice()),
            _ => None,
        };
        Sample {
            offset: self.sample_offsets[i],
            residual,
        }
    }

    /// Robots of group `g` as indices.
    pub fn group_members(&self, g: u32) -> impl Iterator<Item = usize> + '_ {
        self.groups[g as usize].iter().map(|&n| n as usize)
    }

    /// Keeps the first `z` samples (at most the problem's): their offsets and residual
    /// indices, so the problem stays consistent.
    pub fn keep_samples(&mut self, z: u32) {
        let z = z.min(self.samples);
        let words = z as usize * self.targets.len();
        self.samples = z;
        self.sample_offsets.truncate(words);
        if !self.sample_residuals.is_empty() {
            self.sample_residuals.truncate(words);
        }
    }

    /// A 128-bit fingerprint of every field: two problems with the same fingerprint are, but
    /// for a hash collision, the same problem. A backend that keeps a problem resident (the
    /// wgpu backend's problem buffer) knows it by this instead of flattening it again and
    /// comparing it word by word on every call. One pass over the problem's numbers, no
    /// allocation.
    pub fn fingerprint(&self) -> u128 {
        // Destructured, so that a new field cannot be left out of the fingerprint.
        let Problem {
            t0,
            dt,
            proximity,
            robots,
            subtasks,
            groups,
            targets,
            obstacles,
            sample_offsets,
            residual_paths,
            sample_residuals,
            tasks,
            samples,
            alpha,
            epsilon,
            rollout,
            execution,
            sensing_radius,
            plan_tracks,
        } = self;
        let mut h = Fingerprint::default();
        h.floats(&[*t0, *dt, *proximity, *alpha, *epsilon, *sensing_radius]);
        h.words(&[*samples, *rollout as u32, *execution as u32]);
        h.len(robots.len());
        for r in robots {
            h.floats(&[r.speed, r.position[0], r.position[1], r.free_at]);
            h.word(u32::from(r.ground));
        }
        h.len(subtasks.len());
        for s in subtasks {
            h.word(s.target);
            h.floats(&[s.duration, s.weight, s.earliest_start]);
            h.u64(s.predecessors);
            h.u64(s.exclusive);
            h.words(&[s.group_start, s.group_count]);
        }
        h.len(groups.len());
        for g in groups {
            h.len(g.len());
            h.words(g);
        }
        let track = |h: &mut Fingerprint, t: &TargetTrack| {
            h.len(t.path.len());
            h.points(&t.path);
            h.len(t.radius.len());
            h.floats(&t.radius);
            h.floats(&[t.max_speed]);
        };
        h.len(targets.len());
        for t in targets {
            track(&mut h, t);
        }
        h.len(obstacles.edges.len());
        for e in &obstacles.edges {
            h.floats(e);
        }
        h.len(obstacles.nodes.len());
        h.points(&obstacles.nodes);
        h.len(obstacles.dist.len());
        h.floats(&obstacles.dist);
        h.len(sample_offsets.len());
        h.points(sample_offsets);
        h.len(residual_paths.len());
        for path in residual_paths {
            h.len(path.len());
            h.points(path);
        }
        h.len(sample_residuals.len());
        h.words(sample_residuals);
        h.len(tasks.len());
        for t in tasks {
            h.floats(&[t.weight, t.floor]);
            h.u64(t.subtasks);
        }
        match plan_tracks {
            None => h.word(0),
            Some(tracks) => {
                h.len(tracks.len() + 1);
                for t in tracks {
                    track(&mut h, t);
                }
            }
        }
        h.finish()
    }

    /// Checks sizes and indices so that backends can index without checks.
    pub fn validate(&self) -> Result<(), ProblemError> {
        let too_large = |what, count, limit| ProblemError::TooLarge { what, count, limit };
        if self.subtasks.len() > MAX_SUBTASKS {
            return Err(too_large("subtasks", self.subtasks.len(), MAX_SUBTASKS));
        }
        if self.robots.len() > MAX_ROBOTS {
            return Err(too_large("robots", self.robots.len(), MAX_ROBOTS));
        }
        let steps = self.steps();
        if steps == 0 && !self.targets.is_empty() {
            return Err(ProblemError::Inconsistent("target tracks are empty".into()));
        }
        for (m, t) in self.targets.iter().enumerate() {
            if t.path.len() != steps || t.radius.len() != steps {
                return Err(ProblemError::Inconsistent(format!(
                    "target {m}: track length differs"
                )));
            }
            if t.radius.iter().any(|r| !r.is_finite() || *r < 0.0) {
                return Err(ProblemError::Inconsistent(format!(
                    "target {m}: radius not finite"
                )));
            }
        }
        let subtask_mask = if self.subtasks.len() == 64 {
            u64::MAX
        } else {
            (1u64 << self.subtasks.len()) - 1
        };
        for (j, s) in self.subtasks.iter().enumerate() {
            if s.target as usize >= self.targets.len() {
                return Err(ProblemError::Inconsistent(format!(
                    "subtask {j}: no target {}",
                    s.target
                )));
            }
            if s.group_count == 0 {
                return Err(ProblemError::NoGroup(j));
            }
            let end = s.group_start as usize + s.group_count as usize;
            if end > self.groups.len() {
                return Err(ProblemError::Inconsistent(format!(
                    "subtask {j}: groups out of range"
                )));
            }
            if (s.predecessors | s.exclusive) & !subtask_mask != 0 || s.predecessors & (1 << j) != 0
            {
                return Err(ProblemError::Inconsistent(format!(
                    "subtask {j}: bad relation mask"
                )));
            }
            if !(s.duration >= 0.0) {
                return Err(ProblemError::Inconsistent(format!(
                    "subtask {j}: negative duration"
                )));
            }
        }
        let robots = self.robots.len() as u32;
        for (g, members) in self.groups.iter().enumerate() {
            let ascending = members.windows(2).all(|w| w[0] < w[1]);
            if members.is_empty() || !ascending || members.iter().any(|&n| n >= robots) {
                return Err(ProblemError::Inconsistent(format!(
                    "group {g} must name robots below {robots} once each, ascending: {members:?}"
                )));
            }
        }
        let v = self.obstacles.nodes.len();
        if v > crate::obstacle_map::MAX_NODES || self.obstacles.dist.len() != v * v {
            return Err(ProblemError::Inconsistent(format!(
                "obstacle graph: {v} nodes (at most {}) with a {v}×{v} distance table",
                crate::obstacle_map::MAX_NODES
            )));
        }
        if self.samples == 0
            || self.sample_offsets.len() != self.samples as usize * self.targets.len()
        {
            return Err(ProblemError::Inconsistent(
                "sample offsets must be samples × targets".into(),
            ));
        }
        if !self.sample_residuals.is_empty() {
            if self.sample_residuals.len() != self.sample_offsets.len() {
                return Err(ProblemError::Inconsistent(
                    "sample residuals must be samples × targets".into(),
                ));
            }
            let paths = self.residual_paths.len();
            if let Some(bad) = self
                .sample_residuals
                .iter()
                .find(|&&r| r != NO_RESIDUAL && r as usize >= paths)
            {
                return Err(ProblemError::Inconsistent(format!(
                    "sample residual {bad} names none of the {paths} residual paths"
                )));
            }
        }
        if let Some((i, _)) = self
            .residual_paths
            .iter()
            .enumerate()
            .find(|(_, r)| r.len() != steps || r.iter().flatten().any(|x| !x.is_finite()))
        {
            return Err(ProblemError::Inconsistent(format!(
                "residual path {i} must have {steps} finite points"
            )));
        }
        if !self.tasks.is_empty() {
            let mut covered = 0u64;
            for (k, task) in self.tasks.iter().enumerate() {
                if task.subtasks & !subtask_mask != 0
                    || task.subtasks & covered != 0
                    || !task.floor.is_finite()
                    || !(task.weight >= 0.0)
                {
                    return Err(ProblemError::Inconsistent(format!(
                        "task {k}: its subtasks overlap another task's or are not in the \
                         problem, or its weight or floor is bad"
                    )));
                }
                covered |= task.subtasks;
            }
            if covered != subtask_mask {
                return Err(ProblemError::Inconsistent(
                    "every subtask must belong to one task of the objective".into(),
                ));
            }
        }
        if let Some(plan) = &self.plan_tracks
            && (plan.len() != self.targets.len()
                || plan
                    .iter()
                    .any(|t| t.path.is_empty() || t.radius.len() != t.path.len()))
        {
            return Err(ProblemError::Inconsistent(
                "plan tracks must be one non-empty track per target".into(),
            ));
        }
        if !(self.sensing_radius >= 0.0 && self.sensing_radius.is_finite()) {
            return Err(ProblemError::Inconsistent(
                "the sensing radius must be zero or positive".into(),
            ));
        }
        if !(self.alpha > 0.0 && self.alpha <= 1.0 && (0.0..=1.0).contains(&self.epsilon)) {
            return Err(ProblemError::Inconsistent(
                "alpha must be in (0,1], epsilon in [0,1]".into(),
            ));
        }
        Ok(())
    }

    /// Checks one plan request: valid indices, no repeats, precedence respected in order.
    pub fn validate_plan(&self, index: usize, plan: &PlanRequest) -> Result<(), ProblemError> {
        let bad = |message: String| ProblemError::BadPlan {
            plan: index,
            message,
        };
        let mut assigned = 0u64;
        for a in &plan.assigned {
            let j = a.subtask as usize;
            let Some(s) = self.subtasks.get(j) else {
                return Err(bad(format!("no subtask {j}")));
            };
            if assigned & (1 << j) != 0 {
                return Err(bad(format!("subtask {j} assigned twice")));
            }
            if s.predecessors & !assigned != 0 {
                return Err(bad(format!("subtask {j} assigned before its predecessors")));
            }
            if a.group < s.group_start || a.group >= s.group_start + s.group_count {
                return Err(bad(format!(
                    "group {} is not feasible for subtask {j}",
                    a.group
                )));
            }
            assigned |= 1 << j;
        }
        Ok(())
    }
}

/// How one sampled world moves one target away from its forecast (see the notes of
/// [`crate::sim`]): the data of a sample, which the simulation reads.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Sample<'a> {
    /// Offset in units of the CP radius.
    pub offset: [f32; 2],
    /// Deviation per step, added after the offset (one per track step).
    pub residual: Option<&'a [[f32; 2]]>,
}

impl Sample<'_> {
    /// The forecast itself (the nominal schedule, the plan model).
    pub const NONE: Sample<'static> = Sample {
        offset: [0.0, 0.0],
        residual: None,
    };

    /// A disc offset only.
    pub fn disc(offset: [f32; 2]) -> Sample<'static> {
        Sample {
            offset,
            residual: None,
        }
    }
}

/// The running state of [`Problem::fingerprint`]: XXH3's 128-bit digest of the problem's
/// numbers, each as its bytes in memory (the fingerprint never leaves the process).
#[derive(Clone, Default)]
struct Fingerprint(xxhash_rust::xxh3::Xxh3);

impl Fingerprint {
    fn word(&mut self, w: u32) {
        self.0.update(&w.to_le_bytes());
    }
    fn words(&mut self, ws: &[u32]) {
        self.0.update(bytemuck::cast_slice(ws));
    }
    fn floats(&mut self, xs: &[f32]) {
        self.0.update(bytemuck::cast_slice(xs));
    }
    fn points(&mut self, ps: &[[f32; 2]]) {
        self.0.update(bytemuck::cast_slice(ps));
    }
    fn u64(&mut self, x: u64) {
        self.0.update(&x.to_le_bytes());
    }
    fn len(&mut self, n: usize) {
        self.u64(n as u64);
    }
    fn finish(self) -> u128 {
        self.0.digest128()
    }
}

#[cfg(test)]
mod tests {
    use crate::testgen::random_problem;

    #[test]
    fn a_change_anywhere_changes_the_fingerprint() {
        let mut base = random_problem(7, 16);
        base.obstacles = crate::testgen::cluttered_map(1);
        assert_eq!(base.fingerprint(), base.clone().fingerprint());
        let last_bit = |x: &mut f32| *x = f32::from_bits(x.to_bits() ^ 1);
        type Change = Box<dyn Fn(&mut super::Problem)>;
        let changes: Vec<(&str, Change)> = vec![
            ("t0", Box::new(|p| p.t0 += 1.0)),
            (
                "a robot's y, last bit",
                Box::new(move |p| last_bit(&mut p.robots[0].position[1])),
            ),
            (
                "a robot's ground flag",
                Box::new(|p| p.robots[1].ground ^= true),
            ),
            (
                "a predecessor",
                Box::new(|p| p.subtasks[1].predecessors ^= 1 << 40),
            ),
            ("a group member", Box::new(|p| p.groups[0][0] ^= 1)),
            (
                "a track's radius",
                Box::new(move |p| last_bit(&mut p.targets[0].radius[2])),
            ),
            (
                "a graph distance",
                Box::new(move |p| last_bit(&mut p.obstacles.dist[1])),
            ),
            (
                "a sample offset",
                Box::new(move |p| last_bit(&mut p.sample_offsets[3][0])),
            ),
            ("the samples", Box::new(|p| p.samples -= 1)),
            (
                "the execution",
                Box::new(|p| {
                    p.execution = match p.execution {
                        super::Execution::Intercept => super::Execution::Pursuit,
                        _ => super::Execution::Intercept,
                    }
                }),
            ),
            (
                "the rollout order",
                Box::new(|p| {
                    p.rollout = match p.rollout {
                        super::RolloutOrder::Uniform => super::RolloutOrder::Earliest,
                        super::RolloutOrder::Earliest => super::RolloutOrder::Uniform,
                    }
                }),
            ),
            (
                "plan tracks",
                Box::new(|p| p.plan_tracks = Some(p.targets.clone())),
            ),
        ];
        let mut seen = vec![base.fingerprint()];
        for (what, change) in changes {
            let mut p = base.clone();
            change(&mut p);
            let f = p.fingerprint();
            assert!(!seen.contains(&f), "{what}: fingerprint unchanged");
            seen.push(f);
        }
    }

    #[test]
    fn keeping_fewer_samples_keeps_the_problem_consistent() {
        let mut with_residuals = 0;
        for seed in 0..16 {
            let full = random_problem(seed, 20);
            with_residuals += usize::from(!full.sample_residuals.is_empty());
            let mut fewer = full.clone();
            fewer.keep_samples(7);
            fewer.validate().expect("consistent after keep_samples");
            assert_eq!(fewer.samples, 7);
            let words = 7 * full.targets.len();
            assert_eq!(fewer.sample_offsets[..], full.sample_offsets[..words]);
            if !full.sample_residuals.is_empty() {
                assert_eq!(fewer.sample_residuals[..], full.sample_residuals[..words]);
            }
            // Never more than the problem has.
            let mut same = full.clone();
            same.keep_samples(100);
            assert_eq!(same.samples, full.samples);
            assert_eq!(same.sample_offsets, full.sample_offsets);
            assert_eq!(same.sample_residuals, full.sample_residuals);
        }
        assert!(with_residuals > 0, "no problem drew residual paths");
    }
}
