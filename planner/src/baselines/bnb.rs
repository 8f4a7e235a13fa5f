//! Branch and bound over assignments (after Liu, Guo & Li 2024): depth-first over the same
//! tree as CP-MCTS (ready subtasks × feasible groups), children ordered by their start time
//! on the predicted tracks, pruned by a lower bound on the average makespan, anytime.
//!
//! Plans are scored by their average makespan on the predicted tracks (no samples, no regions;
//! with static targets this is the paper's "static" baseline). The bound for a partial plan
//! is the objective of the assigned subtasks' ends and, for every unassigned one, its duration
//! after the latest of its earliest start and its assigned predecessors' starts.

use std::time::Instant;

use gpu_rollouts::sim::{SimState, apply, nominal_schedule};
use gpu_rollouts::{Assignment, Backend, Problem};

use super::evaluate;
use crate::mcts::{MctsParams, SearchError, SearchResult, ready_subtasks};

/// Nodes expanded per "iteration" of the shared `max_iterations` cap.
const NODES_PER_ITERATION: usize = 20;

struct Search<'p> {
    problem: &'p Problem,
    started: Instant,
    budget: std::time::Duration,
    node_cap: Option<usize>,
    nodes: usize,
    best: Option<(Vec<Assignment>, f32)>,
    first_solution: std::time::Duration,
    last_improvement: std::time::Duration,
    history: Vec<(std::time::Duration, f32)>,
}

impl Search<'_> {
    fn out_of_budget(&self) -> bool {
        self.best.is_some()
            && (self.started.elapsed() >= self.budget
                || self.node_cap.is_some_and(|c| self.nodes >= c))
    }

    /// Lower bound on the objective of a completion of `state`: the objective of the assigned
    /// subtasks' ends and, for every unassigned one, its duration after the latest of its
    /// earliest start and its assigned predecessors' starts (the objective is increasing in
    /// every end).
    fn bound(&self, state: &SimState) -> f32 {
        let p = self.problem;
        gpu_rollouts::sim::objective(p, |j| {
            if state.scheduled & (1 << j) != 0 {
                return state.end[j];
            }
            let s = &p.subtasks[j];
            let mut start = s.earliest_start.max(p.t0);
            for i in 0..p.subtasks.len() {
                if s.predecessors & (1 << i) != 0 && state.scheduled & (1 << i) != 0 {
                    start = start.max(state.start[i]);
                }
            }
            start + s.duration
        })
    }

    fn dive(&mut self, assigned: &mut Vec<Assignment>, state: &SimState) {
        if self.out_of_budget() {
            return;
        }
        self.nodes += 1;
        let p = self.problem;
        if assigned.len() == p.subtasks.len() {
            let value = gpu_rollouts::sim::average_makespan(p, state);
            if self.best.as_ref().is_none_or(|b| value < b.1) {
                let now = self.started.elapsed();
                if self.best.is_none() {
                    self.first_solution = now;
                }
                self.last_improvement = now;
                self.history.push((now, value));
                self.best = Some((assigned.clone(), value));
            }
            return;
        }
        let mut children: Vec<(f32, Assignment, SimState)> = Vec::new();
        for j in ready_subtasks(p, state.scheduled) {
            let s = &p.subtasks[j];
            for g in s.group_start..s.group_start + s.group_count {
                let a = Assignment {
                    subtask: j as u16,
                    group: g,
                };
                let mut next = state.clone();
                apply(p, &mut next, a);
                children.push((next.start[j], a, next));
            }
        }
        // Earliest-starting children first (the first dive is the greedy plan), ties by index.
        children.sort_by(|x, y| {
            x.0.total_cmp(&y.0)
                .then((x.1.subtask, x.1.group).cmp(&(y.1.subtask, y.1.group)))
        });
        for (_, a, next) in children {
            if let Some((_, best)) = &self.best
                && self.bound(&next) >= *best
            {
                continue;
            }
            assigned.push(a);
            self.dive(assigned, &next);
            assigned.pop();
            if self.out_of_budget() {
                return;
            }
        }
    }
}

/// Runs branch and bound within the budget (and `max_iterations × 20` nodes, if set).
pub fn branch_and_bound(
    problem: &Problem,
    backend: &dyn Backend,
    params: &MctsParams,
) -> Result<SearchResult, SearchError> {
    problem
        .validate()
        .map_err(gpu_rollouts::BackendError::from)?;
    let mut search = Search {
        problem,
        started: Instant::now(),
        budget: params.budget,
        node_cap: params
            .max_iterations
            .map(|i| i.max(1) * NODES_PER_ITERATION),
        nodes: 0,
        best: None,
        first_solution: Default::default(),
        last_improvement: Default::default(),
        history: Vec::new(),
    };
    let root = nominal_schedule(problem, &[]);
    search.dive(&mut Vec::new(), &root);
    let (best, _) = search.best.clone().ok_or(SearchError::NoPlan)?;
    let (eta, mean) = evaluate(problem, backend, best.clone())?;
    Ok(SearchResult {
        best,
        eta,
        mean,
        nodes: search.nodes,
        iterations: search.nodes.div_ceil(NODES_PER_ITERATION),
        simulations: 1,
        polish_simulations: 0,
        polish_samples: 0,
        polish_improvements: 0,
        polish_kicks: 0,
        first_solution: search.first_solution,
        last_improvement: search.last_improvement,
        elapsed: search.started.elapsed(),
        history: search.history,
    })
}
