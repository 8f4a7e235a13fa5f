//! CP-MCTS (paper Alg. 1): Monte Carlo tree search over partial assignments, with children
//! filtered by the CP metric ζ (eq. 5) and complete plans scored by the CVaR of the sampled
//! average makespan, computed by a rollout [`Backend`].
//!
//! A node is a partial assignment (the path of `(subtask, group)` edges from the root). Each
//! iteration selects a leaf by UCT `ξ̄ + Q·sqrt(ln B / b)`, expands it over ready subtasks ×
//! feasible groups, keeps per next subtask the child with the smallest finite ζ (children with
//! ζ = ∞, Remark 1, are never simulated), simulates all kept children in one backend batch
//! (plus optional extra rollouts each), and backpropagates `ξ = 2 − η/η*`. Beside the tree, an
//! optional local search on complete plans (`mcts/polish.rs`, `MctsParams::polish`) takes up to half
//! the simulations.

mod expand;
mod polish;
mod transpose;

use std::time::{Duration, Instant};

use gpu_rollouts::sim::{SimState, nominal_schedule};
use gpu_rollouts::{Assignment, Backend, BackendError, PlanOutcome, PlanRequest, Problem};

/// Search parameters.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MctsParams {
    /// Wall-clock budget t_b; the search is anytime and returns the best plan at the budget.
    pub budget: Duration,
    /// Optional cap on iterations: with it, the result does not depend on machine speed.
    pub max_iterations: Option<usize>,
    /// UCT exploration factor Q.
    pub exploration: f64,
    /// Filter children by ζ (eq. 5); without it every child is simulated.
    pub zeta_filter: bool,
    /// Extra rollouts per simulated child (different seeds).
    pub extra_rollouts: usize,
    /// Seed of the rollout randomness.
    pub seed: u64,
    /// Leaves expanded per backend batch (see [`search_with_leaf_batch`]), and with
    /// [`MctsParams::fill_batches`] the plans per batch; None: the backend's preference (1 on
    /// the CPU, 64 on a software GPU, 4096 on a GPU). The same seed, cap and leaf batch give
    /// the same plan on every backend.
    #[serde(default)]
    pub leaf_batch: Option<usize>,
    /// Share one node between partial assignments that schedule alike (the same subtask
    /// sequence per robot and the same order among exclusive subtasks): such a child is
    /// linked, not simulated again. Runs recorded before this option searched without it.
    #[serde(default)]
    pub transpositions: bool,
    /// With leaf batching on a backend whose calls free the CPU
    /// ([`Backend::frees_the_cpu`]: a hardware GPU), select and expand the next batch while
    /// the backend simulates the current one (the call runs on its own thread); the results
    /// of a batch reach the tree before the batch after next is selected. Runs recorded
    /// before this option searched without it.
    #[serde(default)]
    pub overlap: bool,
    /// Beside the tree, evaluate the incumbent plan's neighbours (one robot swapped in one
    /// group, one subtask moved in the order, robots exchanged between two subtasks) and adopt
    /// a better one (see `mcts/polish.rs`); the polish starts a chunk of plans only while it
    /// has simulated fewer than [`MctsParams::polish_share`] times the tree's. Runs recorded
    /// before this option searched without it.
    #[serde(default)]
    pub polish: bool,
    /// The polish's neighbours include exchanges of robots (or whole groups) between two
    /// subtasks. Runs recorded before this option polished without them.
    #[serde(default)]
    pub polish_exchanges: bool,
    /// How many plans the polish may simulate per plan the tree simulates (counted in plans,
    /// whichever backend runs them, so that every backend makes the same calls). Its plans
    /// cost far less than the tree's: they need no rollout, and most are screened out after a
    /// few samples. Runs recorded before this option shared 1 : 1.
    #[serde(default = "one_to_one")]
    pub polish_share: u32,
    /// When the polish has no descent in progress, every other start is the incumbent changed
    /// by a few random moves (an iterated local search; the moves are drawn from
    /// [`MctsParams::seed`]). Runs recorded before this option polished without kicks.
    #[serde(default)]
    pub polish_kicks: bool,
    /// With leaf batching, size each batch in plans: leaves are selected until their fresh
    /// children make [`MctsParams::leaf_batch`] plans (or that many leaves are selected), and
    /// when the tree has too few selectable leaves for that (early in a search, or beside a
    /// batch in flight), each fresh child of the batch gets the same number of rollouts
    /// (different seeds) so that the batch carries at least `leaf_batch` plans. A device is then
    /// fed calls of the size it asks for ([`Backend::preferred_leaf_batch`]) from the first
    /// one on, and a big batch never turns into a call of `leaf_batch` leaves times their
    /// children. Runs recorded before this option batched leaves only.
    #[serde(default)]
    pub fill_batches: bool,
}

/// The polish's share in runs recorded before [`MctsParams::polish_share`].
fn one_to_one() -> u32 {
    1
}

impl Default for MctsParams {
    fn default() -> Self {
        MctsParams {
            budget: Duration::from_secs(10),
            max_iterations: None,
            exploration: 1.5,
            zeta_filter: true,
            extra_rollouts: 0,
            seed: 0,
            leaf_batch: None,
            transpositions: true,
            overlap: true,
            polish: true,
            polish_exchanges: true,
            polish_share: 8,
            polish_kicks: true,
            fill_batches: true,
        }
    }
}

/// The outcome of a search.
#[derive(Debug, Clone)]
pub struct SearchResult {
    /// The best complete assignment found.
    pub best: Vec<Assignment>,
    /// Its CVaR η*.
    pub eta: f32,
    /// Its mean sampled average makespan.
    pub mean: f32,
    /// Tree nodes created.
    pub nodes: usize,
    /// Iterations run.
    pub iterations: usize,
    /// Plans simulated (by the tree and by the polish).
    pub simulations: usize,
    /// Of those, the plans the polish simulated.
    pub polish_simulations: usize,
    /// Samples the polish's plans ran in all: z each, less for those screened out early.
    pub polish_samples: usize,
    /// Times the polish improved the incumbent.
    pub polish_improvements: usize,
    /// Descents the polish started from a kick (see [`MctsParams::polish_kicks`]).
    pub polish_kicks: usize,
    /// Time to the first complete plan.
    pub first_solution: Duration,
    /// Time of the last improvement of η*.
    pub last_improvement: Duration,
    /// Total search time.
    pub elapsed: Duration,
    /// (time, η*) at every improvement.
    pub history: Vec<(Duration, f32)>,
}

/// Why the search failed.
#[derive(Debug, thiserror::Error)]
pub enum SearchError {
    /// The backend failed.
    #[error(transparent)]
    Backend(#[from] BackendError),
    /// The search method is not available in this build.
    #[error("{0}")]
    Unavailable(String),
    /// No complete plan exists (every child had ζ = ∞).
    #[error(
        "no feasible plan: every expansion was excluded by the CP metric (robots not faster than targets)"
    )]
    NoPlan,
}

#[derive(Debug, Clone)]
struct Node {
    parent: Option<usize>,
    edge: Option<Assignment>,
    children: Vec<usize>,
    expanded: bool,
    /// Nothing left to explore below (complete, or every child excluded or exhausted).
    dead: bool,
    complete: bool,
    visits: u32,
    value: f64,
    /// η of the plan simulated from this node (its own rollout).
    eta: f32,
}

impl Node {
    fn new(parent: Option<usize>, edge: Option<Assignment>) -> Node {
        Node {
            parent,
            edge,
            children: Vec::new(),
            expanded: false,
            dead: false,
            complete: false,
            visits: 0,
            value: 0.0,
            eta: f32::INFINITY,
        }
    }
}

/// The UCT score of a child: mean ξ plus `Q·sqrt(ln B / b)`; unvisited children first.
pub fn uct(mean_value: f64, visits: u32, parent_visits: u32, exploration: f64) -> f64 {
    if visits == 0 {
        return f64::INFINITY;
    }
    mean_value + exploration * ((parent_visits.max(1) as f64).ln() / visits as f64).sqrt()
}

/// Ready subtasks of a partial schedule: unassigned, with every predecessor assigned.
pub fn ready_subtasks(problem: &Problem, scheduled: u64) -> Vec<usize> {
    (0..problem.subtasks.len())
        .filter(|&j| {
            scheduled & (1 << j) == 0 && problem.subtasks[j].predecessors & !scheduled == 0
        })
        .collect()
}

/// The CP metric ζ of eq. (5) for a child whose assignment is `assigned`, with `state` its
/// nominal schedule: (Σ completion times + Σ over key subtasks of T̂ᵉ) / |assigned|, where
/// T̂ᵉ = G(T̂)/(min v − v*) and ζ = ∞ when a key subtask's slowest robot is not faster than v*.
/// Completion times are measured from the planning time.
pub fn zeta(problem: &Problem, vstar: &[f32], assigned: &[Assignment], state: &SimState) -> f32 {
    if assigned.is_empty() {
        return 0.0;
    }
    let mut sum = 0.0f32;
    for a in assigned {
        sum += state.end[a.subtask as usize] - problem.t0;
    }
    let (keys, _) = key_subtasks(problem, assigned);
    for a in assigned {
        if keys & (1 << a.subtask) == 0 {
            continue;
        }
        match key_term(problem, vstar, *a, state.end[a.subtask as usize]) {
            Some(term) => sum += term,
            None => return f32::INFINITY,
        }
    }
    sum / assigned.len() as f32
}

/// The key subtasks of `assigned` (eq. 5: first in some robot's sequence and later in no
/// one's) as a bitset, and which robots have a subtask at all.
fn key_subtasks(problem: &Problem, assigned: &[Assignment]) -> (u64, Vec<bool>) {
    let mut first: Vec<Option<u16>> = vec![None; problem.robots.len()];
    let mut later = 0u64;
    for a in assigned {
        for n in problem.group_members(a.group) {
            if first[n].is_none() {
                first[n] = Some(a.subtask);
            } else {
                later |= 1 << a.subtask;
            }
        }
    }
    let mut keys = 0u64;
    for j in first.iter().flatten() {
        if later & (1 << j) == 0 {
            keys |= 1 << j;
        }
    }
    (keys, first.iter().map(Option::is_some).collect())
}

/// The uncertainty term T̂ᵉ = G(T̂)/(min v − v*) of key subtask `a` ending at `end`; None when
/// its slowest robot is not faster than v* (Remark 1: ζ = ∞).
fn key_term(problem: &Problem, vstar: &[f32], a: Assignment, end: f32) -> Option<f32> {
    let m = problem.subtasks[a.subtask as usize].target as usize;
    let slowest = problem
        .group_members(a.group)
        .map(|n| problem.robots[n].speed)
        .fold(f32::INFINITY, f32::min);
    let margin = slowest - vstar.get(m).copied().unwrap_or(0.0);
    if margin <= 0.0 {
        return None;
    }
    let track = &problem.targets[m];
    let h =
        (((end - problem.t0) / problem.dt).round().max(0.0) as usize).min(track.radius.len() - 1);
    Some(track.radius[h] / margin)
}

struct Tree {
    nodes: Vec<Node>,
    /// Simulations pending below each node (leaf batching), indexed like `nodes`.
    in_flight: Vec<u32>,
}

/// Where a selection ended: the nodes from the root to a leaf.
enum Selected {
    /// An unexpanded leaf.
    Leaf(Vec<usize>),
    /// An expanded node whose children all died through another parent (transpositions): it
    /// is dead too, which the caller records along the path.
    Stale(Vec<usize>),
}

impl Tree {
    /// The assignment of node `n`, along its first parents (every path to a node gives an
    /// assignment that schedules alike).
    fn path(&self, mut n: usize) -> Vec<Assignment> {
        let mut out = Vec::new();
        while let Some(e) = self.nodes[n].edge {
            out.push(e);
            n = self.nodes[n].parent.unwrap_or(0);
        }
        out.reverse();
        out
    }

    fn mean(&self, c: usize) -> f64 {
        let ch = &self.nodes[c];
        if ch.visits > 0 {
            ch.value / ch.visits as f64
        } else {
            0.0
        }
    }

    /// The child of `n` with the best UCT score (the first on ties) among those `visits`
    /// admits, with the visits it counts for each.
    fn best_child(
        &self,
        n: usize,
        parent_visits: u32,
        exploration: f64,
        visits: impl Fn(usize) -> Option<u32>,
    ) -> Option<usize> {
        let mut best: Option<(usize, f64)> = None;
        for &c in &self.nodes[n].children {
            let Some(v) = visits(c) else { continue };
            let score = uct(self.mean(c), v, parent_visits, exploration);
            // As a fold keeping the earlier on ties (and replacing a NaN).
            if best.is_none_or(|b| !(b.1 >= score)) {
                best = Some((c, score));
            }
        }
        best.map(|b| b.0)
    }

    /// UCT descent from the root. With leaf batching (WU-UCT) the exploration term counts
    /// pending simulations as visits, and a leaf already selected this round (unexpanded, in
    /// flight) is not selected again; with nothing in flight this is plain UCT. `None` when
    /// the root is dead or nothing selectable is left this round.
    fn select(&self, exploration: f64) -> Option<Selected> {
        let mut path = vec![0];
        loop {
            let n = *path.last()?;
            let node = &self.nodes[n];
            if node.dead {
                return None;
            }
            if !node.expanded {
                return (self.in_flight[n] == 0).then_some(Selected::Leaf(path));
            }
            if node.children.iter().all(|&c| self.nodes[c].dead) {
                return Some(Selected::Stale(path));
            }
            let parent_visits = node.visits + self.in_flight[n];
            let best = self.best_child(n, parent_visits, exploration, |c| {
                let ch = &self.nodes[c];
                (!ch.dead && (ch.expanded || self.in_flight[c] == 0))
                    .then_some(ch.visits + self.in_flight[c])
            });
            path.push(best?);
        }
    }

    /// Adds `delta` pending simulations to every node of `path`.
    fn mark_in_flight(&mut self, path: &[usize], delta: i32) {
        for &n in path {
            self.in_flight[n] = self.in_flight[n].saturating_add_signed(delta);
        }
    }

    /// Adds one visit of value `xi` to `child` and to every node of `path` (its parent's).
    fn backpropagate(&mut self, path: &[usize], child: usize, xi: f64) {
        for &n in path.iter().chain([&child]) {
            self.nodes[n].visits += 1;
            self.nodes[n].value += xi;
        }
    }

    /// Marks the last node of `path` dead when it is expanded and all its children are, then
    /// its ancestors along `path` likewise.
    fn propagate_dead(&mut self, path: &[usize]) {
        for &n in path.iter().rev() {
            let node = &self.nodes[n];
            let all_dead = node.expanded && node.children.iter().all(|&c| self.nodes[c].dead);
            if !all_dead {
                return;
            }
            self.nodes[n].dead = true;
        }
    }
}

/// Runs CP-MCTS on `problem` with v*_m per target in `vstar`.
///
/// Leaves are batched as `params.leaf_batch` says, else as the backend prefers
/// ([`Backend::preferred_leaf_batch`]): the CPU backend runs the classic one-leaf-per-iteration
/// search, a GPU backend several leaves per batch (see [`search_with_leaf_batch`]).
pub fn search(
    problem: &Problem,
    vstar: &[f32],
    backend: &dyn Backend,
    params: &MctsParams,
) -> Result<SearchResult, SearchError> {
    search_with_leaf_batch(
        problem,
        vstar,
        backend,
        params,
        params
            .leaf_batch
            .unwrap_or_else(|| backend.preferred_leaf_batch()),
    )
}

/// Runs CP-MCTS expanding up to `leaf_batch` leaves per backend batch.
///
/// With `leaf_batch ≤ 1` this is Alg. 1 as written: select one leaf, expand it, simulate its
/// kept children in one batch, backpropagate. With more, each round selects up to
/// `leaf_batch` distinct leaves before any result comes back, steering later selections away
/// from earlier ones with in-flight counts (WU-UCT: a path's pending simulations count as
/// visits in the exploration term, not in the mean), then simulates every kept child of every
/// selected leaf in one backend batch — deep enough batches to fill a GPU. Iterations count
/// leaves, so `max_iterations` bounds the expansions either way.
///
/// With `params.transpositions` a child whose assignment schedules like an existing node's
/// (see [`transpose`]) is that node: it is linked, not simulated again, and the tree becomes
/// a DAG whose statistics are updated along the path each selection took.
pub fn search_with_leaf_batch(
    problem: &Problem,
    vstar: &[f32],
    backend: &dyn Backend,
    params: &MctsParams,
    leaf_batch: usize,
) -> Result<SearchResult, SearchError> {
    let mut s = Search::new(problem, vstar, backend, params);
    if leaf_batch <= 1 {
        s.run_sequential()?;
    } else {
        s.run_batched(leaf_batch)?;
    }
    s.finish()
}

/// A kept child of an expansion: a new node to simulate, or an existing one (transposition).
#[derive(Debug, Clone, Copy)]
enum Child {
    /// A new node by this edge, with its key.
    Fresh(Assignment, u128),
    /// An existing node that schedules alike.
    Known(usize),
}

/// A selected leaf with its expansion: the path to it, its assignment and its kept children.
struct Expanded {
    path: Vec<usize>,
    assigned: Vec<Assignment>,
    children: Vec<Child>,
    /// Rollouts (requests) per fresh child.
    rollouts: usize,
}

impl Expanded {
    fn fresh(&self) -> impl Iterator<Item = Assignment> + '_ {
        self.children.iter().filter_map(|c| match c {
            Child::Fresh(a, _) => Some(*a),
            Child::Known(_) => None,
        })
    }
}

/// The backend's outcomes for `requests` (none asked for, no call).
fn simulate(
    backend: &dyn Backend,
    problem: &Problem,
    requests: &[PlanRequest],
) -> Result<Vec<PlanOutcome>, BackendError> {
    if requests.is_empty() {
        Ok(Vec::new())
    } else {
        backend.run(problem, requests)
    }
}

/// Expansions of one batch, each with the range of its requests in the batch.
type Expansions = Vec<(Expanded, std::ops::Range<usize>)>;

/// One backend batch of a leaf-batched search: its expansions and their requests.
#[derive(Default)]
struct Batch {
    expanded: Expansions,
    requests: Vec<PlanRequest>,
}

/// The state of one search.
struct Search<'a> {
    problem: &'a Problem,
    vstar: &'a [f32],
    backend: &'a dyn Backend,
    params: &'a MctsParams,
    start: Instant,
    total: usize,
    tree: Tree,
    /// Node key → node, when transpositions are on.
    known: std::collections::HashMap<u128, usize>,
    best: Option<(Vec<Assignment>, f32, f32)>,
    first_solution: Duration,
    last_improvement: Duration,
    history: Vec<(Duration, f32)>,
    iterations: usize,
    simulations: usize,
    seed_counter: u64,
    polish: polish::Polish,
}

impl<'a> Search<'a> {
    fn new(
        problem: &'a Problem,
        vstar: &'a [f32],
        backend: &'a dyn Backend,
        params: &'a MctsParams,
    ) -> Search<'a> {
        Search {
            problem,
            vstar,
            backend,
            params,
            start: Instant::now(),
            total: problem.subtasks.len(),
            tree: Tree {
                nodes: vec![Node::new(None, None)],
                in_flight: vec![0],
            },
            known: std::collections::HashMap::new(),
            best: None,
            first_solution: Duration::ZERO,
            last_improvement: Duration::ZERO,
            history: Vec::new(),
            iterations: 0,
            simulations: 0,
            seed_counter: 0,
            polish: polish::Polish::new(
                params.polish_exchanges,
                params.polish_kicks.then_some(params.seed),
            ),
        }
    }

    fn stop(&self) -> bool {
        let out_of_budget = self.start.elapsed() >= self.params.budget && self.best.is_some();
        let out_of_iterations = self
            .params
            .max_iterations
            .is_some_and(|m| self.iterations >= m)
            && self.best.is_some();
        out_of_budget || out_of_iterations
    }

    /// The node that already stands for assignments with key `key`, when transpositions are
    /// on.
    fn known_node(&self, key: u128) -> Option<usize> {
        self.params
            .transpositions
            .then(|| self.known.get(&key).copied())
            .flatten()
    }

    /// Expansion of the leaf at the end of `path`: per ready subtask the kept children; marks
    /// the leaf expanded, and dead when nothing is kept.
    fn expand(&mut self, path: Vec<usize>) -> Expanded {
        let problem = self.problem;
        let leaf = *path.last().unwrap_or(&0);
        let assigned = self.tree.path(leaf);
        let parent_state = nominal_schedule(problem, &assigned);
        let mut kept: Vec<(Assignment, f32)> = Vec::new();
        expand::scored_children(
            problem,
            self.vstar,
            &assigned,
            &parent_state,
            self.params.zeta_filter,
            &mut kept,
        );
        let key = self
            .params
            .transpositions
            .then(|| transpose::NodeKey::of(problem, &assigned));
        let children = kept
            .iter()
            .map(|&(a, _)| {
                let k = key.as_ref().map_or(0, |k| k.child(problem, a));
                match self.known_node(k) {
                    Some(id) => Child::Known(id),
                    None => Child::Fresh(a, k),
                }
            })
            .collect();
        // A leaf with children counts as expanded once they are in the tree (`add_children`):
        // until then, with overlapping batches, it is a leaf in flight.
        if kept.is_empty() {
            self.tree.nodes[leaf].expanded = true;
            self.tree.nodes[leaf].dead = true;
            self.tree.propagate_dead(&path);
        }
        Expanded {
            path,
            assigned,
            children,
            rollouts: 1 + self.params.extra_rollouts,
        }
    }

    /// Appends the requests simulating each fresh child of `e` ([`Expanded::rollouts`] each).
    fn requests(&mut self, e: &Expanded, out: &mut Vec<PlanRequest>) {
        for a in e.fresh() {
            let mut plan = e.assigned.clone();
            plan.push(a);
            for _ in 0..e.rollouts {
                self.seed_counter += 1;
                let seed = gpu_rollouts::sim::pcg_hash(
                    (self.params.seed as u32)
                        ^ gpu_rollouts::sim::pcg_hash(self.seed_counter as u32),
                );
                out.push(PlanRequest {
                    assigned: plan.clone(),
                    seed,
                });
            }
        }
    }

    /// Records the outcomes of the tree's simulations: as improvements of η*, and as starts
    /// for the polish.
    fn record_tree(&mut self, outcomes: &[PlanOutcome]) {
        self.record(outcomes);
        if self.params.polish {
            for o in outcomes {
                self.polish.offer(self.problem, &o.assignment, o.cvar);
            }
        }
    }

    /// Records the outcomes of simulated plans as improvements of η*.
    fn record(&mut self, outcomes: &[PlanOutcome]) {
        for o in outcomes {
            if self.best.as_ref().is_none_or(|b| o.cvar < b.1) {
                let now = self.start.elapsed();
                if self.best.is_none() {
                    self.first_solution = now;
                }
                self.last_improvement = now;
                self.history.push((now, o.cvar));
                self.best = Some((o.assignment.clone(), o.cvar, o.mean));
            }
        }
    }

    /// Polishes the incumbent (see [`polish`]) while the polish has simulated fewer plans
    /// than the tree, the budget lasts and the incumbent is not a local optimum. The order of
    /// its calls depends only on what the tree simulated, so it keeps the search
    /// deterministic for a seed, cap and leaf batch.
    fn polish(&mut self) -> Result<(), SearchError> {
        if !self.params.polish {
            return Ok(());
        }
        let share = self.params.polish_share as usize;
        while self.polish.simulations < share * (self.simulations - self.polish.simulations)
            && self.start.elapsed() < self.params.budget
        {
            let Some((incumbent, eta, _)) = &self.best else {
                return Ok(());
            };
            let eta = *eta;
            let chunk = self.polish.next_chunk(
                self.problem,
                self.vstar,
                self.params.zeta_filter,
                (incumbent, eta),
            );
            let Some((chunk, screen)) = chunk else {
                return Ok(()); // nothing left to try until the tree finds more
            };
            let requests: Vec<PlanRequest> = chunk
                .iter()
                .map(|plan| PlanRequest {
                    assigned: plan.clone(),
                    seed: 0,
                })
                .collect();
            let screened = self
                .polish_backend()
                .run_screened(self.problem, &requests, &screen)?;
            self.simulations += screened.len();
            self.polish.simulations += screened.len();
            self.polish.samples += screened.iter().map(|s| s.samples as usize).sum::<usize>();
            let outcomes: Vec<Option<PlanOutcome>> =
                screened.into_iter().map(|s| s.outcome).collect();
            self.polish.take(self.problem, &outcomes);
            // (A plan screened out is no better than the descent's, so no better than η*.)
            let finished: Vec<PlanOutcome> = outcomes.into_iter().flatten().collect();
            self.record(&finished);
            if self.best.as_ref().is_some_and(|b| b.1 < eta) {
                self.polish.improvements += 1;
            }
        }
        Ok(())
    }

    /// The backend of the polish's screened calls: the search's own, or the CPU backend beside
    /// a device that does not take them ([`Backend::takes_screened_batches`]). Either makes
    /// the same decisions (see [`Backend::run_screened`]), so the choice depends on the
    /// backend alone and keeps a seed, cap and batch size giving the same plan on it.
    fn polish_backend(&self) -> &'a dyn Backend {
        if self.backend.takes_screened_batches() {
            self.backend
        } else {
            &gpu_rollouts::CpuBackend
        }
    }

    /// Adds the children of expansion `e`, the fresh ones with their `outcomes` (in order);
    /// returns the new nodes with their outcomes' range.
    fn add_children(
        &mut self,
        e: &Expanded,
        outcomes: &[PlanOutcome],
    ) -> Vec<(usize, std::ops::Range<usize>)> {
        let per_child = e.rollouts;
        let leaf = *e.path.last().unwrap_or(&0);
        let depth = e.assigned.len();
        let mut children = Vec::with_capacity(e.children.len());
        let mut fresh = Vec::new();
        let mut next = 0;
        for child in &e.children {
            let (a, key) = match *child {
                Child::Known(id) => {
                    children.push(id);
                    continue;
                }
                Child::Fresh(a, key) => (a, key),
            };
            let range = next..next + per_child;
            next += per_child;
            // Another leaf of the same batch may have created this node meanwhile.
            if let Some(id) = self.known_node(key) {
                children.push(id);
                continue;
            }
            let id = self.tree.nodes.len();
            let mut node = Node::new(Some(leaf), Some(a));
            // A complete assignment has nothing below it: its value is known, never reselect it.
            node.complete = depth + 1 == self.total;
            node.dead = node.complete;
            node.eta = outcomes[range.clone()]
                .iter()
                .map(|o| o.cvar)
                .fold(f32::INFINITY, f32::min);
            self.tree.nodes.push(node);
            self.tree.in_flight.push(0);
            if self.params.transpositions {
                self.known.insert(key, id);
            }
            children.push(id);
            fresh.push((id, range));
        }
        self.tree.nodes[leaf].children = children;
        self.tree.nodes[leaf].expanded = true;
        self.tree.propagate_dead(&e.path);
        fresh
    }

    fn backpropagate(
        &mut self,
        path: &[usize],
        fresh: &[(usize, std::ops::Range<usize>)],
        outcomes: &[PlanOutcome],
    ) {
        let eta_star = self.best.as_ref().map_or(f32::INFINITY, |b| b.1);
        for (id, range) in fresh {
            for o in &outcomes[range.clone()] {
                self.tree
                    .backpropagate(path, *id, 2.0 - (o.cvar / eta_star) as f64);
            }
        }
    }

    /// Alg. 1: one leaf per iteration.
    fn run_sequential(&mut self) -> Result<(), SearchError> {
        loop {
            if self.stop() {
                break;
            }
            let path = match self.tree.select(self.params.exploration) {
                None => break, // the whole tree is exhausted
                Some(Selected::Stale(path)) => {
                    self.tree.propagate_dead(&path);
                    continue;
                }
                Some(Selected::Leaf(path)) => path,
            };
            self.iterations += 1;
            let e = self.expand(path);
            // Simulation: every fresh child (and its extra rollouts) in one backend batch.
            let mut requests = Vec::new();
            self.requests(&e, &mut requests);
            let outcomes = simulate(self.backend, self.problem, &requests)?;
            self.simulations += outcomes.len();
            self.record_tree(&outcomes);
            if !e.children.is_empty() {
                let fresh = self.add_children(&e, &outcomes);
                self.backpropagate(&e.path, &fresh, &outcomes);
            }
            self.polish()?;
            if self.tree.nodes[0].dead {
                break;
            }
        }
        Ok(())
    }

    /// Selects up to `room` distinct leaves (each path marked in flight) and expands them:
    /// the expansions and the requests simulating their fresh children (each expansion with
    /// its requests' range). With [`MctsParams::fill_batches`] the batch is sized in plans:
    /// leaves are taken until their fresh children make `plans`, and fewer are filled up to
    /// `plans` by giving every fresh child as many rollouts.
    fn select_batch(&mut self, room: usize, plans: usize) -> Batch {
        if self.params.fill_batches {
            return self.select_filled_batch(room, plans);
        }
        let mut paths = Vec::new();
        while paths.len() < room {
            match self.tree.select(self.params.exploration) {
                None => break,
                Some(Selected::Stale(path)) => self.tree.propagate_dead(&path),
                Some(Selected::Leaf(path)) => {
                    self.tree.mark_in_flight(&path, 1);
                    paths.push(path);
                }
            }
        }
        self.iterations += paths.len();
        let mut batch = Batch::default();
        for path in paths {
            let e = self.expand(path);
            let first = batch.requests.len();
            self.requests(&e, &mut batch.requests);
            batch.expanded.push((e, first..batch.requests.len()));
        }
        batch
    }

    /// [`Search::select_batch`] sized in plans (see [`MctsParams::fill_batches`]): each leaf
    /// is expanded as it is selected, until `room` leaves or fresh children for `plans` plans.
    fn select_filled_batch(&mut self, room: usize, plans: usize) -> Batch {
        let per_child = 1 + self.params.extra_rollouts;
        let mut expanded = Vec::new();
        let mut fresh = 0;
        while expanded.len() < room && fresh * per_child < plans {
            match self.tree.select(self.params.exploration) {
                None => break,
                Some(Selected::Stale(path)) => self.tree.propagate_dead(&path),
                Some(Selected::Leaf(path)) => {
                    self.tree.mark_in_flight(&path, 1);
                    let e = self.expand(path);
                    fresh += e.fresh().count();
                    expanded.push(e);
                }
            }
        }
        self.iterations += expanded.len();
        // Too few fresh children: every one gets as many rollouts as fill the batch.
        let rollouts = if fresh > 0 {
            per_child.max(plans.div_ceil(fresh))
        } else {
            per_child
        };
        let mut batch = Batch::default();
        for mut e in expanded {
            e.rollouts = rollouts;
            let first = batch.requests.len();
            self.requests(&e, &mut batch.requests);
            batch.expanded.push((e, first..batch.requests.len()));
        }
        batch
    }

    /// Brings a simulated batch into the tree: clears its in-flight marks, records every
    /// outcome (η* over the whole batch), then adds each leaf's children and backpropagates.
    fn integrate(&mut self, expanded: &Expansions, outcomes: &[PlanOutcome]) {
        self.simulations += outcomes.len();
        for (e, _) in expanded {
            self.tree.mark_in_flight(&e.path, -1);
        }
        self.record_tree(outcomes);
        for (e, range) in expanded {
            if !e.children.is_empty() {
                let fresh = self.add_children(e, &outcomes[range.clone()]);
                self.backpropagate(&e.path, &fresh, &outcomes[range.clone()]);
            }
        }
    }

    /// How many leaves the next batch may take: `leaf_batch`, or fewer near the iteration cap.
    fn room(&self, leaf_batch: usize) -> usize {
        self.params
            .max_iterations
            .filter(|_| self.best.is_some())
            .map_or(leaf_batch, |m| {
                m.saturating_sub(self.iterations).clamp(1, leaf_batch)
            })
    }

    /// Leaf batching with in-flight counts: up to `leaf_batch` leaves per backend batch.
    fn run_batched(&mut self, leaf_batch: usize) -> Result<(), SearchError> {
        if self.params.overlap && self.backend.frees_the_cpu() {
            return self.run_overlapped(leaf_batch);
        }
        loop {
            if self.stop() {
                break;
            }
            let batch = self.select_batch(self.room(leaf_batch), leaf_batch);
            if batch.expanded.is_empty() {
                break; // exhausted (nothing can be in flight between rounds)
            }
            let outcomes = simulate(self.backend, self.problem, &batch.requests)?;
            self.integrate(&batch.expanded, &outcomes);
            self.polish()?;
            if self.tree.nodes[0].dead {
                break;
            }
        }
        Ok(())
    }

    /// [`Search::run_batched`] with the backend call of each batch on its own thread while
    /// the next batch is selected and expanded (its leaves steer clear of the batch in
    /// flight). Every step happens in a fixed order, whatever the threads' timing: select and
    /// expand batch k + 1 and send it (so the backend holds two calls, k running and k + 1
    /// queued), wait for batch k, integrate it, polish (the polish's own calls run meanwhile,
    /// on the CPU beside a device that does not take them). So the same seed, cap and batch
    /// size give the same plan.
    fn run_overlapped(&mut self, leaf_batch: usize) -> Result<(), SearchError> {
        let (problem, backend) = (self.problem, self.backend);
        std::thread::scope(|scope| {
            type Call<'s> =
                std::thread::ScopedJoinHandle<'s, Result<Vec<PlanOutcome>, BackendError>>;
            let mut in_flight: Option<(Expansions, Call)> = None;
            loop {
                let next = if self.stop() || self.tree.nodes[0].dead {
                    Batch::default()
                } else {
                    self.select_batch(self.room(leaf_batch), leaf_batch)
                };
                // Sent at once: its requests are fixed, and what happens below until the next
                // selection does not depend on when it comes back.
                let sent = (!next.expanded.is_empty()).then(|| {
                    let requests = next.requests;
                    let call = scope.spawn(move || simulate(backend, problem, &requests));
                    (next.expanded, call)
                });
                match in_flight.take() {
                    Some((expanded, call)) => {
                        let outcomes: Vec<PlanOutcome> = match call.join() {
                            Ok(result) => result?,
                            Err(panic) => std::panic::resume_unwind(panic),
                        };
                        self.integrate(&expanded, &outcomes);
                        self.polish()?;
                    }
                    // Exhausted or out of budget, nothing in flight.
                    None if sent.is_none() => return Ok(()),
                    None => {}
                }
                // (Nothing sent while a batch was in flight: everything selectable was in
                // flight; the next round selects again.)
                in_flight = sent;
            }
        })
    }

    fn finish(self) -> Result<SearchResult, SearchError> {
        let (best, eta, mean) = self.best.ok_or(SearchError::NoPlan)?;
        Ok(SearchResult {
            best,
            eta,
            mean,
            nodes: self.tree.nodes.len(),
            iterations: self.iterations,
            simulations: self.simulations,
            polish_simulations: self.polish.simulations,
            polish_samples: self.polish.samples,
            polish_improvements: self.polish.improvements,
            polish_kicks: self.polish.kicked,
            first_solution: self.first_solution,
            last_improvement: self.last_improvement,
            elapsed: self.start.elapsed(),
            history: self.history,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use gpu_rollouts::{CpuBackend, ObstacleMap, RobotState, SubtaskSpec, TargetTrack};

    /// Two robots (speeds 1 and 3) and two subtasks on a target moving at 2 m/s; subtask 1
    /// must follow subtask 0.
    fn tiny() -> Problem {
        let steps = 300;
        let path: Vec<[f32; 2]> = (0..steps).map(|h| [20.0 + 2.0 * h as f32, 0.0]).collect();
        let spec = |preds: u64| SubtaskSpec {
            target: 0,
            duration: 2.0,
            weight: 1.0,
            earliest_start: 0.0,
            predecessors: preds,
            exclusive: 0,
            group_start: 0,
            group_count: 2,
        };
        Problem {
            t0: 0.0,
            dt: 1.0,
            proximity: 1.0,
            robots: vec![
                RobotState {
                    speed: 1.0,
                    ground: false,
                    position: [0.0, 0.0],
                    free_at: 0.0,
                },
                RobotState {
                    speed: 3.0,
                    ground: false,
                    position: [0.0, 0.0],
                    free_at: 0.0,
                },
            ],
            subtasks: vec![spec(0), spec(0b01)],
            groups: vec![vec![0], vec![1]],
            targets: vec![TargetTrack {
                path,
                radius: vec![1.0; steps],
                max_speed: 3.0,
            }],
            obstacles: ObstacleMap::default(),
            sample_offsets: vec![[0.5, 0.0], [-0.5, 0.0]],
            samples: 2,
            alpha: 0.5,
            epsilon: 0.0,
            execution: gpu_rollouts::Execution::Rendezvous,
            plan_tracks: None,
            sensing_radius: 0.0,
            rollout: gpu_rollouts::RolloutOrder::Uniform,
            residual_paths: Vec::new(),
            sample_residuals: Vec::new(),
            tasks: Vec::new(),
        }
    }

    #[test]
    fn expansion_offers_only_ready_subtasks() {
        let p = tiny();
        assert_eq!(ready_subtasks(&p, 0), vec![0]);
        assert_eq!(ready_subtasks(&p, 0b01), vec![1]);
        assert!(ready_subtasks(&p, 0b11).is_empty());
    }

    #[test]
    fn zeta_is_infinite_for_robots_not_faster_than_the_target() {
        let p = tiny();
        let vstar = [2.0f32];
        let slow = [Assignment {
            subtask: 0,
            group: 0,
        }];
        let fast = [Assignment {
            subtask: 0,
            group: 1,
        }];
        assert_eq!(
            zeta(&p, &vstar, &slow, &nominal_schedule(&p, &slow)),
            f32::INFINITY
        );
        let z = zeta(&p, &vstar, &fast, &nominal_schedule(&p, &fast));
        assert!(z.is_finite() && z > 0.0, "{z}");
    }

    #[test]
    fn children_with_infinite_zeta_are_never_simulated() {
        let p = tiny();
        let params = MctsParams {
            budget: Duration::from_secs(5),
            max_iterations: Some(50),
            ..MctsParams::default()
        };
        let r = search(&p, &[2.0], &CpuBackend, &params).expect("a plan with the fast robot");
        // The slow robot (group 0) can never appear: its children have ζ = ∞.
        assert!(r.best.iter().all(|a| a.group == 1), "{:?}", r.best);
        assert!(r.eta.is_finite());
        // When every group is too slow, there is no plan at all.
        let err = search(&p, &[5.0], &CpuBackend, &params).expect_err("no robot is fast enough");
        assert!(err.to_string().contains("no feasible plan"), "{err}");
    }

    #[test]
    fn search_is_deterministic_for_a_seed() {
        let p = tiny();
        let params = MctsParams {
            max_iterations: Some(20),
            budget: Duration::from_secs(5),
            ..MctsParams::default()
        };
        let a = search(&p, &[0.5], &CpuBackend, &params).expect("plan");
        let b = search(&p, &[0.5], &CpuBackend, &params).expect("plan");
        assert_eq!(a.best, b.best);
        assert_eq!(a.eta, b.eta);
        assert_eq!(a.nodes, b.nodes);
    }

    #[test]
    fn params_recorded_before_exchanges_and_the_share_polish_as_they_did() {
        let mut recorded = serde_json::to_value(MctsParams::default()).expect("serialize");
        let fields = recorded.as_object_mut().expect("an object");
        assert!(fields.remove("polish_exchanges").is_some());
        assert!(fields.remove("polish_share").is_some());
        assert!(fields.remove("polish_kicks").is_some());
        assert!(fields.remove("fill_batches").is_some());
        let old: MctsParams = serde_json::from_value(recorded).expect("deserialize");
        assert!(!old.polish_exchanges);
        assert_eq!(old.polish_share, 1);
        assert!(!old.polish_kicks);
        // Runs recorded before filled batches batched leaves only.
        assert!(!old.fill_batches);
        let new = MctsParams::default();
        assert!(new.polish_exchanges && new.polish_kicks && new.fill_batches);
    }

    #[test]
    fn screening_the_polish_s_plans_changes_no_decision_and_saves_samples() {
        let (mut full, mut run) = (0, 0);
        for seed in 0..10u32 {
            let p = gpu_rollouts::testgen::random_problem(seed, 50);
            let vstar = vec![0.0; p.targets.len()];
            let params = MctsParams {
                max_iterations: Some(80),
                budget: Duration::from_secs(60),
                seed: seed as u64,
                ..MctsParams::default()
            };
            let screened = search(&p, &vstar, &CpuBackend, &params).expect("search");
            let exact =
                search(&p, &vstar, &gpu_rollouts::testgen::RunsInFull, &params).expect("search");
            assert_eq!((&screened.best, screened.eta), (&exact.best, exact.eta));
            assert_eq!(screened.simulations, exact.simulations);
            assert_eq!(screened.polish_simulations, exact.polish_simulations);
            assert_eq!(screened.polish_improvements, exact.polish_improvements);
            assert_eq!(exact.polish_samples, exact.polish_simulations * 50);
            full += exact.polish_samples;
            run += screened.polish_samples;
        }
        assert!(
            run * 10 < full * 9,
            "{run} of {full} samples run: screening saved too little"
        );
    }

    /// Records the size of every batch it runs (on the CPU backend).
    struct Counting(std::sync::Mutex<Vec<usize>>);

    impl Backend for Counting {
        fn name(&self) -> String {
            "counting".into()
        }
        fn preferred_leaf_batch(&self) -> usize {
            8
        }
        fn run(
            &self,
            problem: &Problem,
            plans: &[PlanRequest],
        ) -> Result<Vec<PlanOutcome>, BackendError> {
            self.0.lock().expect("lock").push(plans.len());
            CpuBackend.run(problem, plans)
        }
    }

    /// Four independent subtasks on two targets, three robots with one group each.
    fn wide() -> Problem {
        let steps = 200;
        let track = |x: f32| TargetTrack {
            path: (0..steps).map(|h| [x + 0.5 * h as f32, 10.0]).collect(),
            radius: vec![1.0; steps],
            max_speed: 1.0,
        };
        let spec = |target: u32| SubtaskSpec {
            target,
            duration: 3.0,
            weight: 1.0,
            earliest_start: 0.0,
            predecessors: 0,
            exclusive: 0,
            group_start: 0,
            group_count: 3,
        };
        let robot = |x: f32| RobotState {
            speed: 4.0,
            ground: false,
            position: [x, 0.0],
            free_at: 0.0,
        };
        Problem {
            t0: 0.0,
            dt: 1.0,
            proximity: 1.0,
            robots: vec![robot(0.0), robot(40.0), robot(80.0)],
            subtasks: vec![spec(0), spec(1), spec(0), spec(1)],
            groups: vec![vec![0], vec![1], vec![2]],
            targets: vec![track(10.0), track(70.0)],
            obstacles: ObstacleMap::default(),
            sample_offsets: vec![[0.3, 0.0], [-0.3, 0.2], [0.0, -0.5], [0.1, 0.1]],
            samples: 2,
            alpha: 0.5,
            epsilon: 0.1,
            execution: gpu_rollouts::Execution::Rendezvous,
            plan_tracks: None,
            sensing_radius: 0.0,
            rollout: gpu_rollouts::RolloutOrder::Uniform,
            residual_paths: Vec::new(),
            sample_residuals: Vec::new(),
            tasks: Vec::new(),
        }
    }

    #[test]
    fn the_default_search_on_the_cpu_is_the_sequential_one() {
        let p = wide();
        let params = MctsParams {
            max_iterations: Some(30),
            ..MctsParams::default()
        };
        assert_eq!(CpuBackend.preferred_leaf_batch(), 1);
        let a = search(&p, &[1.0, 1.0], &CpuBackend, &params).expect("plan");
        let b = search_with_leaf_batch(&p, &[1.0, 1.0], &CpuBackend, &params, 1).expect("plan");
        assert_eq!((a.best, a.eta, a.nodes), (b.best, b.eta, b.nodes));
    }

    #[test]
    fn leaf_batching_fills_batches_with_distinct_leaves() {
        let p = wide();
        // Without transpositions every simulated child is a node of its own (and without the
        // polish every batch is the tree's).
        let params = MctsParams {
            max_iterations: Some(40),
            transpositions: false,
            overlap: false,
            polish: false,
            fill_batches: false,
            ..MctsParams::default()
        };
        let seq = Counting(Default::default());
        let r1 = search_with_leaf_batch(&p, &[1.0, 1.0], &seq, &params, 1).expect("plan");
        let batched = Counting(Default::default());
        // `search` takes the backend's preference (8 leaves).
        let r8 = search(&p, &[1.0, 1.0], &batched, &params).expect("plan");
        let seq_sizes = seq.0.into_inner().expect("lock");
        let sizes = batched.0.into_inner().expect("lock");
        // The first round can only take the root; later rounds take several leaves at once.
        assert_eq!(sizes[0], seq_sizes[0]);
        let widest = sizes.iter().max().copied().unwrap_or(0);
        assert!(
            widest > *seq_sizes.iter().max().expect("ran"),
            "{sizes:?} vs {seq_sizes:?}"
        );
        assert!(sizes.len() < seq_sizes.len(), "fewer, larger batches");
        // Same number of expansions, no leaf expanded twice: one node per simulated child.
        assert_eq!(r8.iterations, 40);
        assert_eq!(r1.iterations, 40);
        assert_eq!(r8.nodes, 1 + r8.simulations);
        assert!(r8.eta.is_finite() && r8.best.len() == 4);
    }

    #[test]
    fn filled_batches_carry_the_batch_size_in_plans_and_are_deterministic() {
        let p = wide();
        let params = MctsParams {
            max_iterations: Some(40),
            transpositions: false,
            overlap: false,
            polish: false,
            ..MctsParams::default()
        };
        assert!(params.fill_batches, "the default");
        let run = |params: &MctsParams| {
            let b = Counting(Default::default());
            let r = search_with_leaf_batch(&p, &[1.0, 1.0], &b, params, 32).expect("plan");
            (r, b.0.into_inner().expect("lock"))
        };
        let (r, sizes) = run(&params);
        let (again, sizes_again) = run(&params);
        assert_eq!(
            (&r.best, r.eta, r.nodes, &sizes),
            (&again.best, again.eta, again.nodes, &sizes_again)
        );
        // Every call carries the batch: the root's few children take several rollouts each
        // (as many each, so a call may hold up to one rollout per child more than the batch),
        // and a call filled by leaves holds at most one leaf's children beyond it.
        assert!(sizes.len() >= 2, "{sizes:?}");
        assert!(sizes.iter().all(|&n| (32..64).contains(&n)), "{sizes:?}");
        assert!(r.eta.is_finite() && r.best.len() == 4);
        // Leaf batches without filling: the first call is the root's children alone.
        let (_, unfilled) = run(&MctsParams {
            fill_batches: false,
            ..params.clone()
        });
        assert!(unfilled[0] < 32, "{unfilled:?}");
    }

    /// A device that does not take screened batches (as the wgpu backend), counting its calls.
    struct NoScreens(Counting);

    impl Backend for NoScreens {
        fn name(&self) -> String {
            "no screens".into()
        }
        fn takes_screened_batches(&self) -> bool {
            false
        }
        fn run(
            &self,
            problem: &Problem,
            plans: &[PlanRequest],
        ) -> Result<Vec<PlanOutcome>, BackendError> {
            self.0.run(problem, plans)
        }
    }

    #[test]
    fn the_polish_runs_on_the_cpu_beside_a_device_that_does_not_take_its_batches() {
        let p = gpu_rollouts::testgen::random_problem(3, 8);
        let vstar = vec![0.0; p.targets.len()];
        let params = MctsParams {
            max_iterations: Some(60),
            budget: Duration::from_secs(60),
            overlap: false,
            ..MctsParams::default()
        };
        let taking = Counting(Default::default());
        let a = search_with_leaf_batch(&p, &vstar, &taking, &params, 4).expect("plan");
        let refusing = NoScreens(Counting(Default::default()));
        let b = search_with_leaf_batch(&p, &vstar, &refusing, &params, 4).expect("plan");
        assert!(a.polish_simulations > 0, "the polish ran");
        // The same decisions, wherever the polish's plans ran.
        assert_eq!(
            (&a.best, a.eta, a.simulations, a.polish_simulations),
            (&b.best, b.eta, b.simulations, b.polish_simulations)
        );
        let plans = |c: Counting| c.0.into_inner().expect("lock").iter().sum::<usize>();
        assert_eq!(plans(taking), a.simulations, "every call on the backend");
        assert_eq!(
            plans(refusing.0),
            b.simulations - b.polish_simulations,
            "only the tree's calls on the device"
        );
    }

    #[test]
    fn the_polish_leaves_a_local_optimum_and_improves_on_the_tree() {
        let (mut optima, mut improved) = (0, 0);
        for seed in 0..16u32 {
            let p = gpu_rollouts::testgen::random_problem(seed, 8);
            let vstar = vec![0.0; p.targets.len()];
            let params = MctsParams {
                max_iterations: Some(60),
                budget: Duration::from_secs(60),
                seed: seed as u64,
                ..MctsParams::default()
            };
            let mut s = Search::new(&p, &vstar, &CpuBackend, &params);
            s.run_sequential().expect("search");
            let (best, eta, _) = s.best.clone().expect("a plan");
            // A chunk starts only while the polish has simulated fewer plans than its share of
            // the tree's.
            let share = params.polish_share as usize;
            assert!(
                s.polish.simulations
                    < share * (s.simulations - s.polish.simulations) + polish::CHUNK
            );
            improved += usize::from(s.polish.improvements > 0);
            if !s.polish.is_local_optimum(&p, &best) {
                continue; // the polish ran out of its share
            }
            optima += 1;
            // No neighbour is better: evaluate them all at once.
            let requests: Vec<PlanRequest> =
                polish::neighbours(&p, Some(&polish::GroupIndex::new(&p)), &vstar, true, &best)
                    .into_iter()
                    .map(|assigned| PlanRequest { assigned, seed: 0 })
                    .collect();
            for o in CpuBackend.run(&p, &requests).expect("simulate") {
                assert!(o.cvar >= eta, "neighbour {:?} beats {best:?}", o.assignment);
            }
            // The search with the polish is deterministic for a seed and cap.
            let again = search(&p, &vstar, &CpuBackend, &params).expect("search");
            assert_eq!((again.best, again.eta), (best, eta));
        }
        assert!(
            optima >= 8,
            "{optima} of 16 searches ended at a local optimum"
        );
        assert!(
            improved >= 4,
            "the polish improved {improved} of 16 searches"
        );
    }

    #[test]
    fn batched_search_is_deterministic_and_honours_zeta() {
        let p = tiny();
        let params = MctsParams {
            max_iterations: Some(30),
            ..MctsParams::default()
        };
        let a = search_with_leaf_batch(&p, &[2.0], &CpuBackend, &params, 4).expect("plan");
        let b = search_with_leaf_batch(&p, &[2.0], &CpuBackend, &params, 4).expect("plan");
        assert_eq!((&a.best, a.eta, a.nodes), (&b.best, b.eta, b.nodes));
        assert!(a.best.iter().all(|x| x.group == 1), "{:?}", a.best);
        let err = search_with_leaf_batch(&p, &[5.0], &CpuBackend, &params, 4)
            .expect_err("no robot is fast enough");
        assert!(err.to_string().contains("no feasible plan"), "{err}");
    }

    /// The CPU backend posing as a device (its calls free the CPU), answering each call at
    /// once or, when `slow`, after a pseudo-random delay of 0–3 ms drawn from the call's
    /// number.
    #[derive(Default)]
    struct Device {
        slow: bool,
        calls: std::sync::atomic::AtomicU32,
    }

    impl Backend for Device {
        fn name(&self) -> String {
            "device".into()
        }
        fn frees_the_cpu(&self) -> bool {
            true
        }
        fn run(
            &self,
            problem: &Problem,
            plans: &[PlanRequest],
        ) -> Result<Vec<PlanOutcome>, BackendError> {
            let k = self
                .calls
                .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            if self.slow {
                let delay = gpu_rollouts::sim::pcg_hash(k) % 4;
                std::thread::sleep(Duration::from_millis(delay as u64));
            }
            CpuBackend.run(problem, plans)
        }
    }

    #[test]
    fn overlapped_batches_give_the_same_plan_whatever_the_backend_s_timing() {
        let (mut capped, mut differ) = (0, 0);
        for seed in 0..12u32 {
            let p = gpu_rollouts::testgen::random_problem(seed, 8);
            let vstar = vec![0.0; p.targets.len()];
            let params = MctsParams {
                max_iterations: Some(40),
                ..MctsParams::default()
            };
            assert!(params.overlap, "overlap is the default");
            let run = |backend: &dyn Backend, params: &MctsParams| {
                let r = search_with_leaf_batch(&p, &vstar, backend, params, 6).expect("plan");
                (r.best, r.eta, r.nodes, r.iterations, r.simulations)
            };
            let fast = run(&Device::default(), &params);
            let slow = Device {
                slow: true,
                ..Device::default()
            };
            assert_eq!(fast, run(&slow, &params), "seed {seed}");
            assert!(fast.3 <= 40, "the cap counts leaves in flight too");
            capped += usize::from(fast.3 == 40);
            // Without overlap (or on a backend that keeps the CPU busy) the batched search is
            // timing-independent as well, and searches another tree.
            let plain = MctsParams {
                overlap: false,
                ..params.clone()
            };
            let plain_fast = run(&Device::default(), &plain);
            assert_eq!(plain_fast, run(&slow, &plain), "seed {seed}");
            assert_eq!(plain_fast, run(&CpuBackend, &params), "seed {seed}");
            differ += usize::from(plain_fast.2 != fast.2 || plain_fast.4 != fast.4);
        }
        assert!(capped >= 3, "only {capped} searches reached the cap");
        assert!(differ >= 1, "overlap never changed the tree: did it run?");
    }

    /// The best η over every complete assignment of the ζ-filtered tree, by depth-first
    /// enumeration.
    fn best_complete(p: &Problem, vstar: &[f32], assigned: &mut Vec<Assignment>) -> f32 {
        if assigned.len() == p.subtasks.len() {
            let plan = PlanRequest {
                assigned: assigned.clone(),
                seed: 0,
            };
            return gpu_rollouts::sim::simulate_plan(p, &plan).cvar;
        }
        let mut kept = Vec::new();
        let state = nominal_schedule(p, assigned);
        expand::scored_children(p, vstar, assigned, &state, true, &mut kept);
        let mut best = f32::INFINITY;
        for (a, _) in kept {
            assigned.push(a);
            best = best.min(best_complete(p, vstar, assigned));
            assigned.pop();
        }
        best
    }

    #[test]
    fn transpositions_exhaust_the_tree_with_fewer_nodes_and_miss_no_plan() {
        let p = wide();
        let vstar = [1.0, 1.0];
        // Leaf batch 4 on a "device" overlaps the batches.
        let exhaustive = |transpositions: bool, leaf_batch: usize| {
            let params = MctsParams {
                budget: Duration::from_secs(60),
                transpositions,
                ..MctsParams::default()
            };
            search_with_leaf_batch(&p, &vstar, &Device::default(), &params, leaf_batch)
                .expect("plan")
        };
        let optimum = best_complete(&p, &vstar, &mut Vec::new());
        for leaf_batch in [1, 4] {
            let (on, off) = (exhaustive(true, leaf_batch), exhaustive(false, leaf_batch));
            // Four independent subtasks on three robots: many orders schedule alike.
            assert!(
                on.nodes < off.nodes && on.simulations < off.simulations,
                "{} nodes / {} simulations against {} / {}",
                on.nodes,
                on.simulations,
                off.nodes,
                off.simulations
            );
            for r in [&on, &off] {
                assert!(
                    r.eta <= optimum,
                    "η {} above the tree's best {optimum}",
                    r.eta
                );
                assert_eq!(r.best.len(), 4);
            }
        }
    }

    #[test]
    fn uct_prefers_unvisited_then_balances_value_and_exploration() {
        assert_eq!(uct(0.0, 0, 10, 1.5), f64::INFINITY);
        // Same mean: the less visited child scores higher.
        assert!(uct(1.0, 2, 20, 1.5) > uct(1.0, 10, 20, 1.5));
        // No exploration: the mean decides.
        assert!(uct(1.2, 10, 20, 0.0) > uct(1.1, 1, 20, 0.0));
        // The exploration term is Q·sqrt(ln B / b).
        let expected = 0.5 + 1.5 * ((20f64).ln() / 4.0).sqrt();
        assert!((uct(0.5, 4, 20, 1.5) - expected).abs() < 1e-12);
    }
}
