//! Polish: a local search around the incumbent, run beside the tree search.
//!
//! The tree improves a plan one prefix at a time; a plan that is one small change away from a
//! better one can wait long for the tree to reach that change. So the search also evaluates
//! the incumbent's neighbours, with the same backend and the same objective (the CVaR of the
//! sampled average makespan, on the same samples), and adopts a better one as the new
//! incumbent. A neighbour of a complete plan
//! - gives one subtask a group that differs from its own by one robot (a robot swapped for
//!   another capable one), or
//! - moves one subtask to another place in the assignment order (which changes the robots'
//!   sequences and the order among exclusive subtasks), keeping precedence.
//!
//! Neighbours that schedule exactly like the plan or like an earlier neighbour (see
//! [`super::transpose`]) are dropped, and so are those whose CP metric ζ is infinite when the
//! ζ filter is on (the tree never simulates those). The rest are evaluated best nominal
//! average makespan first, in chunks; the first chunk holding a better plan moves the descent
//! to the best plan of that chunk. A descent whose whole neighbourhood holds nothing better
//! has reached a local optimum and stops.
//!
//! A descent starts from the incumbent whenever a new one arrives. When the incumbent is a
//! local optimum, the next descent starts from the best plan the tree has simulated that no
//! descent has started from or passed through (the tree's [`POOL`] best distinct plans are
//! kept for this), so the polish's share of the work keeps searching.

use std::collections::HashSet;

use gpu_rollouts::sim::{average_makespan, nominal_schedule};
use gpu_rollouts::{Assignment, PlanOutcome, Problem};

use super::transpose::NodeKey;
use super::zeta;

/// Plans evaluated per backend call of the polish.
pub(super) const CHUNK: usize = 32;

/// How many of the tree's best distinct plans are kept as starts of later descents.
pub(super) const POOL: usize = 8;

/// A local search in progress.
#[derive(Debug)]
struct Descent {
    plan: Vec<Assignment>,
    eta: f32,
    /// Its neighbours, best nominal first (None: not generated yet), and how many were
    /// evaluated.
    queue: Option<Vec<Vec<Assignment>>>,
    next: usize,
}

/// The polish's state between chunks.
#[derive(Debug, Default)]
pub(super) struct Polish {
    descent: Option<Descent>,
    /// Keys of the plans a descent started from or passed through.
    visited: HashSet<u128>,
    /// Keys of the plans found to be local optima (kept for the tests' checks only).
    #[cfg(test)]
    optima: HashSet<u128>,
    /// The tree's best distinct plans not yet visited, best first: (η, key, plan).
    pool: Vec<(f32, u128, Vec<Assignment>)>,
    /// Plans the polish has simulated.
    pub(super) simulations: usize,
    /// Chunks that improved the incumbent.
    pub(super) improvements: usize,
}

impl Polish {
    /// Offers a complete plan the tree simulated, with its η, as a start of a later descent.
    pub(super) fn offer(&mut self, problem: &Problem, plan: &[Assignment], eta: f32) {
        if self.pool.len() == POOL && self.pool.last().is_some_and(|w| eta >= w.0) {
            return;
        }
        let key = NodeKey::of(problem, plan).key;
        if self.visited.contains(&key) || self.pool.iter().any(|p| p.1 == key) {
            return;
        }
        let at = self.pool.partition_point(|p| p.0 <= eta);
        self.pool.insert(at, (eta, key, plan.to_vec()));
        self.pool.truncate(POOL);
    }

    /// The next chunk of plans to evaluate, or None when there is nothing left to try (the
    /// incumbent and every kept plan visited). A new `incumbent` (plan, η) takes over from the
    /// descent in progress.
    pub(super) fn next_chunk(
        &mut self,
        problem: &Problem,
        vstar: &[f32],
        zeta_filter: bool,
        incumbent: (&[Assignment], f32),
    ) -> Option<&[Vec<Assignment>]> {
        let incumbent_key = NodeKey::of(problem, incumbent.0).key;
        if !self.visited.contains(&incumbent_key) {
            self.start(incumbent_key, incumbent.0.to_vec(), incumbent.1);
        }
        loop {
            match &mut self.descent {
                None => {
                    if self.pool.is_empty() {
                        return None;
                    }
                    let (eta, key, plan) = self.pool.remove(0);
                    self.start(key, plan, eta);
                }
                Some(d) => {
                    let queue = d
                        .queue
                        .get_or_insert_with(|| neighbours(problem, vstar, zeta_filter, &d.plan));
                    if d.next < queue.len() {
                        break;
                    }
                    #[cfg(test)]
                    self.optima.insert(NodeKey::of(problem, &d.plan).key);
                    self.descent = None;
                }
            }
        }
        let d = self.descent.as_mut()?;
        let queue = d.queue.as_ref()?;
        let start = d.next;
        d.next = (start + CHUNK).min(queue.len());
        Some(&queue[start..d.next])
    }

    /// Takes the outcomes of the last chunk: the descent moves to the best of them when it
    /// beats the plan it is at.
    pub(super) fn take(&mut self, problem: &Problem, outcomes: &[PlanOutcome]) {
        let Some(best) = outcomes.iter().min_by(|a, b| a.cvar.total_cmp(&b.cvar)) else {
            return;
        };
        if self.descent.as_ref().is_some_and(|d| best.cvar < d.eta) {
            let key = NodeKey::of(problem, &best.assignment).key;
            self.start(key, best.assignment.clone(), best.cvar);
        }
    }

    /// Whether `plan`'s whole neighbourhood was evaluated and held nothing better.
    #[cfg(test)]
    pub(super) fn is_local_optimum(&self, problem: &Problem, plan: &[Assignment]) -> bool {
        self.optima.contains(&NodeKey::of(problem, plan).key)
    }

    fn start(&mut self, key: u128, plan: Vec<Assignment>, eta: f32) {
        self.visited.insert(key);
        self.pool.retain(|p| p.1 != key);
        self.descent = Some(Descent {
            plan,
            eta,
            queue: None,
            next: 0,
        });
    }
}

/// The neighbours of the complete plan `plan` (see the module's doc), each scheduling unlike
/// `plan` and unlike the others, best nominal average makespan first (generation order on
/// ties).
pub(super) fn neighbours(
    problem: &Problem,
    vstar: &[f32],
    zeta_filter: bool,
    plan: &[Assignment],
) -> Vec<Vec<Assignment>> {
    let mut seen: HashSet<u128> = HashSet::new();
    seen.insert(NodeKey::of(problem, plan).key);
    let mut scored: Vec<(f32, Vec<Assignment>)> = Vec::new();
    let mut consider = |candidate: Vec<Assignment>| {
        if !seen.insert(NodeKey::of(problem, &candidate).key) {
            return;
        }
        let state = nominal_schedule(problem, &candidate);
        if zeta_filter && zeta(problem, vstar, &candidate, &state).is_infinite() {
            return;
        }
        scored.push((average_makespan(problem, &state), candidate));
    };
    // One robot swapped in one subtask's group.
    for (i, a) in plan.iter().enumerate() {
        let own = &problem.groups[a.group as usize];
        let s = &problem.subtasks[a.subtask as usize];
        for g in s.group_start..s.group_start + s.group_count {
            let other = &problem.groups[g as usize];
            if g == a.group || other.len() != own.len() {
                continue;
            }
            let shared = other.iter().filter(|n| own.contains(n)).count();
            if shared + 1 == own.len() {
                let mut candidate = plan.to_vec();
                candidate[i].group = g;
                consider(candidate);
            }
        }
    }
    // One subtask moved to another place, behind all its predecessors and before all its
    // successors.
    for i in 0..plan.len() {
        for k in 0..plan.len() {
            if k != i && can_move(problem, plan, i, k) {
                let mut candidate = plan.to_vec();
                let a = candidate.remove(i);
                candidate.insert(k, a);
                consider(candidate);
            }
        }
    }
    scored.sort_by(|a, b| a.0.total_cmp(&b.0));
    scored.into_iter().map(|(_, p)| p).collect()
}

/// Whether moving `plan[i]` to index `k` (of the plan without it) keeps every subtask behind
/// its predecessors: it passes no predecessor moving earlier and no successor moving later.
fn can_move(problem: &Problem, plan: &[Assignment], i: usize, k: usize) -> bool {
    let j = plan[i].subtask;
    let passed = if k < i { &plan[k..i] } else { &plan[i + 1..=k] };
    passed.iter().all(|b| {
        if k < i {
            problem.subtasks[j as usize].predecessors & (1 << b.subtask) == 0
        } else {
            problem.subtasks[b.subtask as usize].predecessors & (1 << j) == 0
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use gpu_rollouts::testgen;

    /// Every subtask exactly once, each after all its predecessors.
    fn in_precedence_order(problem: &Problem, plan: &[Assignment]) -> bool {
        let mut done = 0u64;
        for a in plan {
            let s = &problem.subtasks[a.subtask as usize];
            if s.predecessors & !done != 0 || done & (1 << a.subtask) != 0 {
                return false;
            }
            done |= 1 << a.subtask;
        }
        done.count_ones() as usize == problem.subtasks.len()
    }

    #[test]
    fn neighbours_keep_precedence_and_differ_by_one_change() {
        let mut checked = 0;
        for seed in 0..24u32 {
            let problem = testgen::random_problem(seed, 8);
            let vstar = vec![0.0; problem.targets.len()];
            let plans = testgen::random_plans(&problem, seed, 3);
            for p in plans {
                let plan = gpu_rollouts::sim::rollout(&problem, &p);
                assert!(in_precedence_order(&problem, &plan));
                let near = neighbours(&problem, &vstar, true, &plan);
                let mut keys = HashSet::new();
                keys.insert(NodeKey::of(&problem, &plan).key);
                let mut last = f32::NEG_INFINITY;
                for n in &near {
                    assert!(in_precedence_order(&problem, n), "{n:?} from {plan:?}");
                    assert!(keys.insert(NodeKey::of(&problem, n).key), "a duplicate");
                    let value = average_makespan(&problem, &nominal_schedule(&problem, n));
                    assert!(value >= last, "not best nominal first");
                    last = value;
                    // Either the same order with one group changed by one robot, or the same
                    // assignments in another order.
                    let regrouped: Vec<usize> =
                        (0..plan.len()).filter(|&i| plan[i] != n[i]).collect();
                    let same_subtasks = plan.iter().zip(n).all(|(a, b)| a.subtask == b.subtask);
                    if same_subtasks {
                        assert_eq!(regrouped.len(), 1);
                        let (a, b) = (plan[regrouped[0]], n[regrouped[0]]);
                        let (ga, gb) = (
                            &problem.groups[a.group as usize],
                            &problem.groups[b.group as usize],
                        );
                        assert_eq!(ga.len(), gb.len());
                        assert_eq!(ga.iter().filter(|r| gb.contains(r)).count() + 1, ga.len());
                    } else {
                        let mut x = plan.clone();
                        let mut y = n.clone();
                        x.sort_by_key(|a| a.subtask);
                        y.sort_by_key(|a| a.subtask);
                        assert_eq!(x, y, "a move keeps every assignment");
                    }
                    checked += 1;
                }
            }
        }
        assert!(checked > 200, "{checked} neighbours checked");
    }

    #[test]
    fn the_pool_keeps_the_best_distinct_unvisited_plans_and_descents_start_from_them() {
        let problem = testgen::random_problem(3, 8);
        let vstar = vec![0.0; problem.targets.len()];
        let plans: Vec<Vec<Assignment>> = testgen::random_plans(&problem, 3, 40)
            .iter()
            .map(|p| gpu_rollouts::sim::rollout(&problem, p))
            .collect();
        let distinct: HashSet<u128> = plans.iter().map(|p| NodeKey::of(&problem, p).key).collect();
        assert!(distinct.len() > POOL, "{} distinct plans", distinct.len());
        let mut polish = Polish::default();
        for (i, plan) in plans.iter().enumerate() {
            polish.offer(&problem, plan, 100.0 - i as f32);
            polish.offer(&problem, plan, 100.0 - i as f32); // twice: kept once
        }
        assert_eq!(polish.pool.len(), POOL);
        assert!(
            polish.pool.windows(2).all(|w| w[0].0 <= w[1].0),
            "best first"
        );
        let keys: HashSet<u128> = polish.pool.iter().map(|p| p.1).collect();
        assert_eq!(keys.len(), POOL, "distinct");
        // The best offered plans (the last ones) are the ones kept, bar alike ones.
        let best_key = NodeKey::of(&problem, &plans[39]).key;
        assert_eq!(polish.pool[0].1, best_key);
        // The incumbent is descended first; it leaves the pool and is never offered again.
        let (eta, _, incumbent) = polish.pool[0].clone();
        let chunk = polish.next_chunk(&problem, &vstar, true, (&incumbent, eta));
        assert!(chunk.is_some_and(|c| !c.is_empty() && c.len() <= CHUNK));
        assert!(polish.pool.iter().all(|p| p.1 != best_key));
        polish.offer(&problem, &incumbent, eta);
        assert!(polish.pool.iter().all(|p| p.1 != best_key));
        // Exhausting its neighbourhood with nothing better makes it a local optimum, and the
        // next descent starts from the best kept plan.
        while polish.descent.as_ref().is_some_and(|d| d.plan == incumbent) {
            let next = polish.pool[0].1;
            if polish
                .next_chunk(&problem, &vstar, true, (&incumbent, eta))
                .is_none()
            {
                break;
            }
            if polish.descent.as_ref().is_some_and(|d| d.plan != incumbent) {
                assert_eq!(
                    NodeKey::of(&problem, &polish.descent.as_ref().unwrap().plan).key,
                    next
                );
            }
        }
        assert!(polish.is_local_optimum(&problem, &incumbent));
        assert!(polish.descent.is_some(), "a descent from a kept plan");
    }

    #[test]
    fn every_order_respecting_move_is_offered_unless_it_schedules_alike() {
        // Against brute force: every permutation by one move that keeps precedence is either
        // offered or schedules like the plan or like an offered neighbour.
        for seed in 0..12u32 {
            let problem = testgen::random_problem(seed, 6);
            let vstar = vec![0.0; problem.targets.len()];
            let p = &testgen::random_plans(&problem, seed, 1)[0];
            let plan = gpu_rollouts::sim::rollout(&problem, p);
            let offered: HashSet<u128> = neighbours(&problem, &vstar, false, &plan)
                .iter()
                .map(|n| NodeKey::of(&problem, n).key)
                .chain([NodeKey::of(&problem, &plan).key])
                .collect();
            for i in 0..plan.len() {
                for k in 0..plan.len() {
                    let mut moved = plan.clone();
                    let a = moved.remove(i);
                    moved.insert(k, a);
                    if in_precedence_order(&problem, &moved) {
                        let key = NodeKey::of(&problem, &moved).key;
                        assert!(offered.contains(&key), "move {i}→{k} of {plan:?} missing");
                    }
                }
            }
        }
    }
}
