//! CP-MCTS (paper Alg. 1): Monte Carlo tree search over partial assignments, with children
//! filtered by the CP metric ζ (eq. 5) and complete plans scored by the CVaR of the sampled
//! average makespan, computed by a rollout [`Backend`].
//!
//! A node is a partial assignment (the path of `(subtask, group)` edges from the root). Each
//! iteration selects a leaf by UCT `ξ̄ + Q·sqrt(ln B / b)`, expands it over ready subtasks ×
//! feasible groups, keeps per next subtask the child with the smallest finite ζ (children with
//! ζ = ∞, Remark 1, are never simulated), simulates all kept children in one backend batch
//! (plus optional extra rollouts each), and backpropagates `ξ = 2 − η/η*`.

use std::time::{Duration, Instant};

use gpu_rollouts::sim::{SimState, nominal_schedule};
use gpu_rollouts::{Assignment, Backend, BackendError, PlanRequest, Problem};

/// Search parameters.
#[derive(Debug, Clone)]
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
    /// Plans simulated.
    pub simulations: usize,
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
    // Key subtasks: first in some robot's sequence and not later in anyone's.
    let robots = problem.robots.len();
    let mut first: Vec<Option<u16>> = vec![None; robots];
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
    for a in assigned {
        let j = a.subtask as usize;
        if keys & (1 << j) == 0 {
            continue;
        }
        let m = problem.subtasks[j].target as usize;
        let slowest = problem
            .group_members(a.group)
            .map(|n| problem.robots[n].speed)
            .fold(f32::INFINITY, f32::min);
        let margin = slowest - vstar.get(m).copied().unwrap_or(0.0);
        if margin <= 0.0 {
            return f32::INFINITY;
        }
        let track = &problem.targets[m];
        let h = (((state.end[j] - problem.t0) / problem.dt).round().max(0.0) as usize)
            .min(track.radius.len() - 1);
        sum += track.radius[h] / margin;
    }
    sum / assigned.len() as f32
}

struct Tree {
    nodes: Vec<Node>,
}

impl Tree {
    fn path(&self, mut n: usize) -> Vec<Assignment> {
        let mut out = Vec::new();
        while let Some(e) = self.nodes[n].edge {
            out.push(e);
            n = self.nodes[n].parent.unwrap_or(0);
        }
        out.reverse();
        out
    }

    fn select(&self, exploration: f64) -> Option<usize> {
        let mut n = 0;
        loop {
            let node = &self.nodes[n];
            if node.dead {
                return None;
            }
            if !node.expanded {
                return Some(n);
            }
            let best = node
                .children
                .iter()
                .copied()
                .filter(|&c| !self.nodes[c].dead)
                .map(|c| {
                    let ch = &self.nodes[c];
                    let mean = if ch.visits > 0 {
                        ch.value / ch.visits as f64
                    } else {
                        0.0
                    };
                    (c, uct(mean, ch.visits, node.visits, exploration))
                })
                .fold(None, |acc: Option<(usize, f64)>, x| match acc {
                    Some(a) if a.1 >= x.1 => Some(a),
                    _ => Some(x),
                });
            match best {
                Some((c, _)) => n = c,
                None => return Some(n),
            }
        }
    }

    fn backpropagate(&mut self, mut n: usize, xi: f64) {
        loop {
            self.nodes[n].visits += 1;
            self.nodes[n].value += xi;
            match self.nodes[n].parent {
                Some(p) => n = p,
                None => return,
            }
        }
    }

    /// Marks `n` dead when it has children and all are dead, up the tree.
    fn propagate_dead(&mut self, mut n: usize) {
        loop {
            let node = &self.nodes[n];
            let all_dead = node.expanded && node.children.iter().all(|&c| self.nodes[c].dead);
            if !all_dead {
                return;
            }
            self.nodes[n].dead = true;
            match self.nodes[n].parent {
                Some(p) => n = p,
                None => return,
            }
        }
    }
}

/// Runs CP-MCTS on `problem` with v*_m per target in `vstar`.
pub fn search(
    problem: &Problem,
    vstar: &[f32],
    backend: &dyn Backend,
    params: &MctsParams,
) -> Result<SearchResult, SearchError> {
    let start = Instant::now();
    let total = problem.subtasks.len();
    let mut tree = Tree {
        nodes: vec![Node::new(None, None)],
    };
    let mut best: Option<(Vec<Assignment>, f32, f32)> = None;
    let (mut first_solution, mut last_improvement) = (Duration::ZERO, Duration::ZERO);
    let mut history = Vec::new();
    let (mut iterations, mut simulations) = (0usize, 0usize);
    let mut seed_counter: u64 = 0;

    loop {
        let out_of_budget = start.elapsed() >= params.budget && best.is_some();
        let out_of_iterations =
            params.max_iterations.is_some_and(|m| iterations >= m) && best.is_some();
        if out_of_budget || out_of_iterations {
            break;
        }
        let Some(leaf) = tree.select(params.exploration) else {
            break; // the whole tree is exhausted
        };
        iterations += 1;

        // Expansion.
        let mut assigned = tree.path(leaf);
        let parent_state = nominal_schedule(problem, &assigned);
        let mut kept: Vec<(Assignment, f32)> = Vec::new();
        for j in ready_subtasks(problem, parent_state.scheduled) {
            let s = &problem.subtasks[j];
            let mut best_child: Option<(Assignment, f32)> = None;
            for g in s.group_start..s.group_start + s.group_count {
                let a = Assignment {
                    subtask: j as u16,
                    group: g,
                };
                let mut state = parent_state.clone();
                gpu_rollouts::sim::apply(problem, &mut state, a, &|_| [0.0, 0.0]);
                // The child's assignment is the parent's plus `a`: extend in place, no copy.
                assigned.push(a);
                let z = zeta(problem, vstar, &assigned, &state);
                assigned.pop();
                if !z.is_finite() {
                    continue; // Remark 1: never simulated
                }
                if params.zeta_filter {
                    if best_child.is_none_or(|b| z < b.1) {
                        best_child = Some((a, z));
                    }
                } else {
                    kept.push((a, z));
                }
            }
            kept.extend(best_child);
        }
        tree.nodes[leaf].expanded = true;
        if kept.is_empty() {
            tree.nodes[leaf].dead = true;
            tree.propagate_dead(leaf);
            if tree.nodes[0].dead {
                break;
            }
            continue;
        }

        // Simulation: every kept child (and its extra rollouts) in one backend batch.
        let per_child = 1 + params.extra_rollouts;
        let mut requests = Vec::with_capacity(kept.len() * per_child);
        for (a, _) in &kept {
            let mut plan = assigned.clone();
            plan.push(*a);
            for _ in 0..per_child {
                seed_counter += 1;
                let seed = gpu_rollouts::sim::pcg_hash(
                    (params.seed as u32) ^ gpu_rollouts::sim::pcg_hash(seed_counter as u32),
                );
                requests.push(PlanRequest {
                    assigned: plan.clone(),
                    seed,
                });
            }
        }
        let outcomes = backend.run(problem, &requests)?;
        simulations += outcomes.len();
        let mut child_nodes = Vec::with_capacity(kept.len());
        for (i, (a, _)) in kept.iter().enumerate() {
            let id = tree.nodes.len();
            let mut node = Node::new(Some(leaf), Some(*a));
            // A complete assignment has nothing below it: its value is known, never reselect it.
            node.complete = assigned.len() + 1 == total;
            node.dead = node.complete;
            tree.nodes.push(node);
            child_nodes.push(id);
            let mut child_best = f32::INFINITY;
            for o in &outcomes[i * per_child..(i + 1) * per_child] {
                child_best = child_best.min(o.cvar);
                if best.as_ref().is_none_or(|b| o.cvar < b.1) {
                    let now = start.elapsed();
                    if best.is_none() {
                        first_solution = now;
                    }
                    last_improvement = now;
                    history.push((now, o.cvar));
                    best = Some((o.assignment.clone(), o.cvar, o.mean));
                }
            }
            tree.nodes[id].eta = child_best;
        }
        tree.nodes[leaf].children = child_nodes.clone();
        tree.propagate_dead(leaf);
        let eta_star = best.as_ref().map_or(f32::INFINITY, |b| b.1);
        for (k, &id) in child_nodes.iter().enumerate() {
            for o in &outcomes[k * per_child..(k + 1) * per_child] {
                tree.backpropagate(id, 2.0 - (o.cvar / eta_star) as f64);
            }
        }
    }

    let (best, eta, mean) = best.ok_or(SearchError::NoPlan)?;
    Ok(SearchResult {
        best,
        eta,
        mean,
        nodes: tree.nodes.len(),
        iterations,
        simulations,
        first_solution,
        last_improvement,
        elapsed: start.elapsed(),
        history,
    })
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
            groups: vec![0b01, 0b10],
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
