//! The batch rollout and CVaR engine of CP-MCTS.
//!
//! This crate knows nothing of LTL or trees: it takes a flat [`Problem`] (robots, subtasks with
//! precedence/exclusion bitsets, feasible groups, predicted target tracks with CP radii,
//! obstacles, sample offsets) and a batch of partial plans, completes each plan with the
//! ε-greedy rollout, simulates it against `z` sampled target trajectories and returns its
//! completed assignment and the CVaR of the sampled average makespan.
//!
//! One semantics ([`sim`]), several backends behind [`Backend`]: [`CpuBackend`] is the
//! reference (rayon over plans) and what CI runs by default; [`WgpuBackend`] runs the same
//! semantics as wgpu compute shaders (`shaders/rollouts.wgsl`), and [`select_backend`] picks
//! one from `cpu|gpu|auto` (environment override `UMBRELLA_BACKEND`).

pub mod layout;
pub mod obstacle_map;
pub mod problem;
pub mod sim;
pub mod testgen;
pub mod wgpu_backend;

pub use layout::KernelShape;
pub use obstacle_map::ObstacleMap;
pub use problem::{
    Assignment, Execution, MAX_ROBOTS, MAX_SUBTASKS, NO_RESIDUAL, PlanRequest, Problem,
    ProblemError, RobotState, RolloutOrder, SubtaskSpec, TargetTrack, TaskTerm, group_of,
};
pub use sim::{PlanOutcome, Sample};
pub use wgpu_backend::{
    ArrivalQuery, BackendChoice, GpuInitError, GpuStats, Kernels, MAX_GPU_SAMPLES, Selected,
    UnknownBackend, WgpuBackend, WgpuOptions, select_backend,
};

use rayon::prelude::*;

/// Why a backend could not run a batch.
#[derive(Debug, thiserror::Error)]
pub enum BackendError {
    /// The problem or a plan is malformed.
    #[error(transparent)]
    Problem(#[from] ProblemError),
    /// The device failed (lost, out of memory, …); the caller may fall back to the CPU.
    #[error("device error: {0}")]
    Device(String),
}

/// Something that completes and evaluates batches of partial plans.
pub trait Backend: Send + Sync {
    /// Human-readable name, e.g. `cpu (2 threads)` or the GPU adapter's name.
    fn name(&self) -> String;

    /// How many tree leaves a search should expand per batch to keep this backend busy
    /// (1: no leaf batching, the classic sequential search).
    fn preferred_leaf_batch(&self) -> usize {
        1
    }

    /// Whether a call leaves the CPU free while it runs (a hardware device), so that a search
    /// gains by selecting its next batch meanwhile (false: the call keeps every core busy).
    fn frees_the_cpu(&self) -> bool {
        false
    }

    /// Completes and evaluates every plan of the batch against `problem`.
    ///
    /// The result has one [`PlanOutcome`] per plan, in order, and depends only on the inputs
    /// (plans carry their own seeds), so results are reproducible.
    fn run(
        &self,
        problem: &Problem,
        plans: &[PlanRequest],
    ) -> Result<Vec<PlanOutcome>, BackendError>;
}

/// A shared backend is a backend (e.g. one GPU backend used by a search and read for its
/// statistics).
impl<B: Backend + ?Sized> Backend for std::sync::Arc<B> {
    fn name(&self) -> String {
        (**self).name()
    }
    fn preferred_leaf_batch(&self) -> usize {
        (**self).preferred_leaf_batch()
    }
    fn frees_the_cpu(&self) -> bool {
        (**self).frees_the_cpu()
    }
    fn run(
        &self,
        problem: &Problem,
        plans: &[PlanRequest],
    ) -> Result<Vec<PlanOutcome>, BackendError> {
        (**self).run(problem, plans)
    }
}

/// The longest prefix of assignments common to every plan of `plans` (at least one).
fn common_prefix(plans: &[PlanRequest]) -> &[Assignment] {
    let first = &plans[0].assigned;
    let len = plans[1..].iter().fold(first.len(), |len, p| {
        first[..len]
            .iter()
            .zip(&p.assigned)
            .take_while(|(a, b)| a == b)
            .count()
    });
    &first[..len]
}

/// The reference backend: [`sim::simulate_plan`] in parallel over plans with rayon.
#[derive(Debug, Clone, Copy, Default)]
pub struct CpuBackend;

impl Backend for CpuBackend {
    fn name(&self) -> String {
        format!("cpu ({} threads)", rayon::current_num_threads())
    }

    fn run(
        &self,
        problem: &Problem,
        plans: &[PlanRequest],
    ) -> Result<Vec<PlanOutcome>, BackendError> {
        problem.validate()?;
        for (i, p) in plans.iter().enumerate() {
            problem.validate_plan(i, p)?;
        }
        // Plans that extend one node of a search share its assignment: its schedules are
        // built once per run of such plans, and each plan is simulated from there.
        let runs: Vec<&[PlanRequest]> = plans
            .chunk_by(|a, b| {
                a.assigned.split_last().map(|x| x.1) == b.assigned.split_last().map(|x| x.1)
            })
            .collect();
        let prefixes: Vec<sim::PrefixStates> = runs
            .iter()
            .map(|run| sim::PrefixStates::new(problem, common_prefix(run)))
            .collect();
        let groups = sim::GroupRuns::new(problem);
        let jobs: Vec<(&PlanRequest, &sim::PrefixStates)> = runs
            .iter()
            .zip(&prefixes)
            .flat_map(|(run, prefix)| run.iter().map(move |p| (p, prefix)))
            .collect();
        Ok(jobs
            .par_iter()
            .map(|(p, prefix)| sim::simulate_plan_after(problem, p, prefix, &groups))
            .collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The children of one node, as a search sends them: the node's assignment plus one edge.
    fn children_of(problem: &Problem, parent: &PlanRequest) -> Vec<PlanRequest> {
        let scheduled = parent.assigned.iter().fold(0u64, |m, a| m | 1 << a.subtask);
        problem
            .subtasks
            .iter()
            .enumerate()
            .filter(|(j, s)| scheduled & (1 << j) == 0 && s.predecessors & !scheduled == 0)
            .flat_map(|(j, s)| (s.group_start..s.group_start + s.group_count).map(move |g| (j, g)))
            .enumerate()
            .map(|(i, (j, group))| {
                let mut assigned = parent.assigned.clone();
                assigned.push(Assignment {
                    subtask: j as u16,
                    group,
                });
                PlanRequest {
                    assigned,
                    seed: parent.seed.wrapping_add(i as u32),
                }
            })
            .collect()
    }

    #[test]
    fn plans_sharing_a_node_give_what_each_gives_alone() {
        let mut shared = 0;
        for seed in 0..12u32 {
            let problem = testgen::random_problem(seed, 8);
            let mut batch = Vec::new();
            for parent in testgen::random_plans(&problem, seed, 4) {
                let children = children_of(&problem, &parent);
                shared += children.len().saturating_sub(1);
                batch.extend(children);
                batch.push(parent); // a run of one
            }
            let alone: Vec<PlanOutcome> = batch
                .iter()
                .map(|p| sim::simulate_plan(&problem, p))
                .collect();
            let together = CpuBackend.run(&problem, &batch).expect("valid batch");
            assert_eq!(together, alone, "seed {seed}");
        }
        assert!(shared > 50, "too few plans shared a node: {shared}");
    }
}
