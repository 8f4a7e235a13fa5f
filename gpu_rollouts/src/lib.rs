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
//! one from `cpu|gpu|auto` (environment override `UMBRELLA_BACKEND`). The wgpu backend is the
//! `wgpu` feature (default on; the planner and the bridges build without it).

pub mod layout;
pub mod obstacle_map;
pub mod problem;
pub mod sim;
pub mod testgen;
#[cfg(feature = "wgpu")]
pub mod wgpu_backend;

pub use layout::{Arithmetic, KernelShape};
pub use obstacle_map::ObstacleMap;
pub use problem::Sample;
pub use problem::{
    Assignment, Execution, MAX_ROBOTS, MAX_SUBTASKS, NO_RESIDUAL, PlanRequest, Problem,
    ProblemError, RobotState, RolloutOrder, SubtaskSpec, TargetTrack, TaskTerm, group_of,
};
pub use sim::PlanOutcome;
#[cfg(feature = "wgpu")]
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

    /// Whether a search should send its screened batches ([`Backend::run_screened`]: the
    /// polish's, small and mostly cut after a few samples on the CPU) to this backend (true)
    /// or to the [`CpuBackend`] beside it (false: a device that runs every plan in full and
    /// pays a fixed cost per call gains nothing from them, and the CPU is free meanwhile).
    fn takes_screened_batches(&self) -> bool {
        true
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

    /// [`Backend::run`] for a caller that only needs to know, of each plan whose CVaR is at
    /// least `screen.cutoff`, that it is (see [`sim::Screen`]): such plans may come back
    /// without an outcome. Every outcome that does come back is exact, and one may come back
    /// for any plan, so a caller must treat an outcome at or above the cutoff like a missing
    /// one; its decisions are then the same whichever backend runs. By default every plan
    /// runs in full (the screen is still checked: a bad one is refused on every backend).
    fn run_screened(
        &self,
        problem: &Problem,
        plans: &[PlanRequest],
        screen: &sim::Screen,
    ) -> Result<Vec<sim::Screened>, BackendError> {
        screen.validate(problem.samples)?;
        Ok(self
            .run(problem, plans)?
            .into_iter()
            .map(|o| sim::Screened {
                outcome: Some(o),
                samples: problem.samples,
            })
            .collect())
    }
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
    fn takes_screened_batches(&self) -> bool {
        (**self).takes_screened_batches()
    }
    fn run(
        &self,
        problem: &Problem,
        plans: &[PlanRequest],
    ) -> Result<Vec<PlanOutcome>, BackendError> {
        (**self).run(problem, plans)
    }
    fn run_screened(
        &self,
        problem: &Problem,
        plans: &[PlanRequest],
        screen: &sim::Screen,
    ) -> Result<Vec<sim::Screened>, BackendError> {
        (**self).run_screened(problem, plans, screen)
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

/// Memory the shared prefixes of a batch's plans alone may hold (see [`CpuBackend::run`]).
const LEVEL_BYTES: usize = 64 << 20;

/// The prefix lengths of `shared` to build schedules for, ascending: every distinct one, or,
/// when their schedules (z + 1 states each) would pass [`LEVEL_BYTES`], fewer of them evenly
/// spread, the shortest always kept (each plan then starts from the deepest one it shares).
fn kept_levels(shared: &[usize], samples: usize) -> Vec<usize> {
    let mut lengths = shared.to_vec();
    lengths.sort_unstable();
    lengths.dedup();
    let per_level = (samples + 1) * std::mem::size_of::<sim::SimState>();
    let most = (LEVEL_BYTES / per_level).max(1);
    if lengths.len() > most {
        let step = lengths.len().div_ceil(most);
        lengths = lengths.into_iter().step_by(step).collect();
    }
    lengths
}

/// For plans that share no node with a neighbour in their batch: an anchor assignment, found
/// by walking down their common prefixes (at each depth, the assignment most of the plans
/// still matching take, while at least two do), and for each plan how many of its first
/// assignments are the anchor's.
fn anchor_prefixes(plans: &[&PlanRequest]) -> (Vec<Assignment>, Vec<usize>) {
    let mut anchor = Vec::new();
    let mut shared = vec![0usize; plans.len()];
    let mut matching: Vec<usize> = (0..plans.len()).collect();
    loop {
        let depth = anchor.len();
        let mut counts: Vec<(Assignment, usize)> = Vec::new();
        for &i in &matching {
            if let Some(&a) = plans[i].assigned.get(depth) {
                match counts.iter_mut().find(|c| c.0 == a) {
                    Some(c) => c.1 += 1,
                    None => counts.push((a, 1)),
                }
            }
        }
        // The first most common one (any choice gives the same results).
        let Some(&(best, n)) = counts.iter().rev().max_by_key(|c| c.1) else {
            break;
        };
        if n < 2 {
            break;
        }
        anchor.push(best);
        matching.retain(|&i| plans[i].assigned.get(depth) == Some(&best));
        for &i in &matching {
            shared[i] = depth + 1;
        }
    }
    (anchor, shared)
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
        CpuBackend::each_plan(problem, plans, sim::simulate_plan_after)
    }

    fn run_screened(
        &self,
        problem: &Problem,
        plans: &[PlanRequest],
        screen: &sim::Screen,
    ) -> Result<Vec<sim::Screened>, BackendError> {
        screen.validate(problem.samples)?;
        CpuBackend::each_plan(problem, plans, |problem, p, prefix, runs| {
            sim::simulate_plan_screened(problem, p, prefix, runs, screen)
        })
    }
}

impl CpuBackend {
    /// Validates the batch and runs `simulate` on every plan in parallel, each from the
    /// longest prefix schedules it shares with others (built once), in order.
    fn each_plan<T: Send>(
        problem: &Problem,
        plans: &[PlanRequest],
        simulate: impl Fn(&Problem, &PlanRequest, &sim::PrefixStates, &sim::GroupRuns) -> T + Sync,
    ) -> Result<Vec<T>, BackendError> {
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
        let prefixes: Vec<Option<sim::PrefixStates>> = runs
            .iter()
            .map(|run| (run.len() > 1).then(|| sim::PrefixStates::new(problem, common_prefix(run))))
            .collect();
        // Plans alone in their run (a local search's neighbours of one plan, say) share
        // prefixes with one another instead: each is simulated from the longest prefix it
        // shares with an anchor assignment, whose schedules are built one level at a time.
        let alone: Vec<&PlanRequest> = runs
            .iter()
            .filter(|r| r.len() == 1)
            .map(|r| &r[0])
            .collect();
        let (anchor, shared) = anchor_prefixes(&alone);
        let lengths = kept_levels(&shared, problem.samples as usize);
        let mut levels: Vec<sim::PrefixStates> = Vec::with_capacity(lengths.len());
        for (k, &len) in lengths.iter().enumerate() {
            let level = match levels.last() {
                Some(below) => below.extended(problem, &anchor[lengths[k - 1]..len]),
                None => sim::PrefixStates::new(problem, &anchor[..len]),
            };
            levels.push(level);
        }
        let mut next_alone = shared
            .iter()
            .map(|&len| &levels[lengths.partition_point(|&l| l <= len).saturating_sub(1)]);
        let groups = sim::GroupRuns::new(problem);
        let mut jobs: Vec<(&PlanRequest, &sim::PrefixStates)> = Vec::with_capacity(plans.len());
        for (run, prefix) in runs.iter().zip(&prefixes) {
            match prefix {
                Some(prefix) => jobs.extend(run.iter().map(|p| (p, prefix))),
                None => {
                    let prefix = next_alone.next().expect("one level per plan alone");
                    jobs.push((&run[0], prefix));
                }
            }
        }
        Ok(jobs
            .par_iter()
            .map(|(p, prefix)| simulate(problem, p, prefix, &groups))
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

    /// The CPU backend's answers for `batch` equal simulating each plan on its own.
    fn assert_batch_gives_what_each_gives_alone(
        problem: &Problem,
        batch: &[PlanRequest],
        seed: u32,
    ) {
        let alone: Vec<PlanOutcome> = batch
            .iter()
            .map(|p| sim::simulate_plan(problem, p))
            .collect();
        let together = CpuBackend.run(problem, batch).expect("valid batch");
        assert_eq!(together, alone, "seed {seed}");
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
            assert_batch_gives_what_each_gives_alone(&problem, &batch, seed);
        }
        assert!(shared > 50, "too few plans shared a node: {shared}");
    }

    #[test]
    fn screened_plans_give_exact_outcomes_or_are_no_better_than_the_cutoff() {
        let (mut left, mut kept, mut saved) = (0, 0, 0usize);
        for seed in 0..16u32 {
            let samples = if seed % 4 == 3 { 200 } else { 50 };
            let problem = testgen::random_problem(seed, samples);
            let plans: Vec<PlanRequest> = testgen::random_plans(&problem, seed, 12)
                .into_iter()
                .map(|p| PlanRequest {
                    assigned: sim::rollout(&problem, &p),
                    seed: 0,
                })
                .collect();
            let exact = CpuBackend.run(&problem, &plans).expect("valid batch");
            let mut cvars: Vec<f32> = exact.iter().map(|o| o.cvar).collect();
            cvars.sort_by(f32::total_cmp);
            // Cutoffs below, at, between and above the batch's CVaRs; orders: sample order,
            // worst-first for one of the plans, reversed.
            let losses = sim::sample_losses(&problem, &plans[0].assigned);
            let worst = sim::worst_first(&losses);
            let reversed: Vec<u32> = worst.iter().rev().copied().collect();
            for cutoff in [
                f32::NEG_INFINITY,
                cvars[0],
                cvars[cvars.len() / 2],
                f32::INFINITY,
            ] {
                for order in [Vec::new(), worst.clone(), reversed.clone()] {
                    let screen = sim::Screen { cutoff, order };
                    let screened = CpuBackend
                        .run_screened(&problem, &plans, &screen)
                        .expect("valid batch");
                    assert_eq!(screened.len(), plans.len());
                    for (s, e) in screened.iter().zip(&exact) {
                        match &s.outcome {
                            Some(o) => {
                                assert_eq!(o, e, "seed {seed}");
                                assert_eq!(s.samples, samples);
                                kept += 1;
                            }
                            None => {
                                assert!(e.cvar >= cutoff, "seed {seed}: {} < {cutoff}", e.cvar);
                                assert!(s.samples < samples);
                                saved += (samples - s.samples) as usize;
                                left += 1;
                            }
                        }
                        if cutoff == f32::INFINITY {
                            assert!(s.outcome.is_some(), "nothing is at least +inf");
                        }
                    }
                }
            }
        }
        assert!(left > 100 && kept > 100, "{left} left, {kept} kept");
        assert!(saved > 10_000, "{saved} samples saved");
    }

    #[test]
    fn a_screen_order_that_is_not_a_permutation_is_refused() {
        let problem = testgen::random_problem(1, 8);
        let plans = testgen::random_plans(&problem, 1, 2);
        for order in [
            vec![0, 1, 2],
            vec![0, 1, 2, 3, 4, 5, 6, 6],
            vec![0, 1, 2, 3, 4, 5, 6, 8],
        ] {
            let screen = sim::Screen { cutoff: 0.0, order };
            let err = CpuBackend
                .run_screened(&problem, &plans, &screen)
                .expect_err("not a permutation");
            assert!(err.to_string().contains("permutation"), "{err}");
            // And by a backend that runs screened batches in full (the trait's default).
            let err = testgen::RunsInFull
                .run_screened(&problem, &plans, &screen)
                .expect_err("not a permutation");
            assert!(err.to_string().contains("permutation"), "{err}");
        }
    }

    #[test]
    fn many_samples_keep_fewer_levels_the_shortest_always() {
        let shared: Vec<usize> = (0..40).rev().chain([3, 3, 7]).collect();
        assert_eq!(kept_levels(&shared, 8), (0..40).collect::<Vec<_>>());
        let few = kept_levels(&shared, 4096);
        let per_level = 4097 * std::mem::size_of::<sim::SimState>();
        assert!(
            few.len() * per_level <= LEVEL_BYTES && few.len() < 40,
            "{few:?}"
        );
        assert_eq!(few[0], 0);
        assert!(few.windows(2).all(|w| w[0] < w[1]));
    }

    #[test]
    fn plans_alone_in_their_run_share_prefixes_and_give_what_each_gives_alone() {
        // A local search's batch: complete plans, each one group changed at one place, in no
        // particular order; each shares the prefix before its change with the others.
        let (mut plans_alone, mut sharing) = (0, 0);
        for seed in 0..13u32 {
            // The last one with so many samples that fewer levels are kept than plans need.
            let samples = if seed == 12 { 3000 } else { 8 };
            let problem = testgen::random_problem(seed, samples);
            let mut batch = Vec::new();
            for base in testgen::random_plans(&problem, seed, 2) {
                let complete = sim::rollout(&problem, &base);
                for (i, a) in complete.iter().enumerate().rev() {
                    let s = &problem.subtasks[a.subtask as usize];
                    if s.group_count > 1 {
                        let mut assigned = complete.clone();
                        assigned[i].group =
                            s.group_start + (a.group - s.group_start + 1) % s.group_count;
                        batch.push(PlanRequest { assigned, seed: 0 });
                    }
                }
                batch.push(PlanRequest {
                    assigned: complete,
                    seed: 0,
                });
            }
            assert_batch_gives_what_each_gives_alone(&problem, &batch, seed);
            let refs: Vec<&PlanRequest> = batch.iter().collect();
            let (anchor, shared) = anchor_prefixes(&refs);
            for (p, &len) in batch.iter().zip(&shared) {
                assert!(p.assigned.starts_with(&anchor[..len]));
            }
            plans_alone += batch.len();
            sharing += shared.iter().filter(|&&len| len > 0).count();
        }
        assert!(
            sharing * 2 > plans_alone,
            "{sharing} of {plans_alone} plans share a prefix"
        );
    }
}
