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
//!   sequences and the order among exclusive subtasks), keeping precedence, or
//! - exchanges robots between two subtasks: one robot of each trades places, or the two
//!   subtasks trade whole groups, where both new groups are feasible. The robots' workload
//!   stays where it was, so such a move often improves a plan that no single swap improves
//!   (a robot swapped in alone lands on a robot that already has work).
//!
//! Neighbours that schedule exactly like the plan or like an earlier neighbour (see
//! [`super::transpose`]) are dropped, and so are those whose CP metric ζ is infinite when the
//! ζ filter is on (the tree never simulates those). The rest are evaluated best nominal
//! average makespan first, in chunks; the first chunk holding a better plan moves the descent
//! to the best plan of that chunk. Only whether a neighbour beats the plan matters, so each is
//! screened ([`Backend::run_screened`](gpu_rollouts::Backend::run_screened)): its samples run
//! worst-for-the-plan first, and it is left as soon as the losses so far show its CVaR to be
//! no better. A descent whose whole neighbourhood holds nothing better
//! has reached a local optimum and stops.
//!
//! A descent starts from the incumbent whenever a new one arrives. When the incumbent is a
//! local optimum, the next descent starts from the best plan the tree has simulated that no
//! descent has started from or passed through (the tree's [`POOL`] best distinct plans are
//! kept for this), so the polish's share of the work keeps searching. With kicks (an iterated
//! local search), every other such start is instead the incumbent changed by [`KICK`] random
//! moves of the neighbourhood, drawn from the search's seed: a descent from there can leave
//! the incumbent's basin, which neither a descent from it nor the tree's plans may reach for
//! a long time.

use std::collections::{HashMap, HashSet};

use gpu_rollouts::sim::{Screen, SimState, apply, average_makespan, sample_losses, worst_first};
use gpu_rollouts::{Assignment, PlanOutcome, Problem};
use rand::rngs::Xoshiro256PlusPlus;
use rand::{RngExt, SeedableRng};
use rayon::prelude::*;

use super::transpose::NodeKey;
use super::zeta;

/// Plans evaluated per backend call of the polish.
pub(super) const CHUNK: usize = 32;

/// How many of the tree's best distinct plans are kept as starts of later descents.
pub(super) const POOL: usize = 8;

/// How many random moves a kick applies to the incumbent (see the module's doc).
pub(super) const KICK: usize = 3;

/// A local search in progress.
#[derive(Debug)]
struct Descent {
    plan: Vec<Assignment>,
    eta: f32,
    /// Its samples, worst first: neighbours are simulated in this order, and left once they
    /// are shown no better than the plan (see [`Screen`]).
    order: Vec<u32>,
    /// Its neighbours, best nominal first (None: not generated yet), and how many were
    /// evaluated.
    queue: Option<Vec<Vec<Assignment>>>,
    next: usize,
}

/// The polish's state between chunks.
#[derive(Debug)]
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
    /// Samples those plans ran in all (see [`Screen`]).
    pub(super) samples: usize,
    /// Chunks that improved the incumbent.
    pub(super) improvements: usize,
    /// Whether neighbours include exchanges between two subtasks.
    exchanges: bool,
    /// The subtasks' groups by their robots, for exchanges (built on the first descent).
    index: Option<GroupIndex>,
    /// The kicks' random moves (None: no kicks), and whether the next descent that needs a
    /// start takes a kick rather than a plan of the pool.
    kicks: Option<Xoshiro256PlusPlus>,
    kick_next: bool,
    /// Descents started from a kick.
    pub(super) kicked: usize,
}

/// Finds a subtask's feasible group by its robots.
#[derive(Debug)]
pub(super) struct GroupIndex {
    by_members: HashMap<(u32, u128), u32>,
}

impl GroupIndex {
    /// Indexes every subtask's groups (groups of more than [`GroupIndex::MAX_MEMBERS`] robots
    /// are left out: no exchange reaches them).
    pub(super) fn new(problem: &Problem) -> Self {
        let mut by_members = HashMap::new();
        for (j, s) in problem.subtasks.iter().enumerate() {
            for g in s.group_start..s.group_start + s.group_count {
                if let Some(key) = Self::pack(problem.groups[g as usize].iter().copied()) {
                    by_members.insert((j as u32, key), g);
                }
            }
        }
        Self { by_members }
    }

    /// The most robots a group may have to be indexed.
    pub(super) const MAX_MEMBERS: usize = 8;

    /// The group of subtask `j` whose robots are `members` (ascending), if it is feasible.
    fn find(&self, j: u16, members: impl Iterator<Item = u32>) -> Option<u32> {
        let key = Self::pack(members)?;
        self.by_members.get(&(u32::from(j), key)).copied()
    }

    /// Ascending robot indices (below 2^16) packed 16 bits each, one more than the index so
    /// that no list is a prefix of another's packing.
    fn pack(members: impl Iterator<Item = u32>) -> Option<u128> {
        let mut key = 0u128;
        for (i, n) in members.enumerate() {
            if i >= Self::MAX_MEMBERS || n >= u16::MAX as u32 {
                return None;
            }
            key |= u128::from(n + 1) << (16 * i);
        }
        Some(key)
    }
}

/// The index of the subtasks' groups (built on first need) when neighbours include exchanges.
fn exchange_index<'a>(
    index: &'a mut Option<GroupIndex>,
    exchanges: bool,
    problem: &Problem,
) -> Option<&'a GroupIndex> {
    if !exchanges {
        return None;
    }
    Some(index.get_or_insert_with(|| GroupIndex::new(problem)))
}

impl Polish {
    /// A polish that has done nothing yet; `exchanges`: whether neighbours include exchanges
    /// of robots between two subtasks; `kicks`: the seed of the kicks' moves, or None for no
    /// kicks.
    pub(super) fn new(exchanges: bool, kicks: Option<u64>) -> Self {
        Self {
            descent: None,
            visited: HashSet::new(),
            #[cfg(test)]
            optima: HashSet::new(),
            pool: Vec::new(),
            simulations: 0,
            samples: 0,
            improvements: 0,
            exchanges,
            index: None,
            kicks: kicks
                .map(|seed| Xoshiro256PlusPlus::seed_from_u64(seed ^ 0x4B1C_4B1C_0000_0001)),
            kick_next: false,
            kicked: 0,
        }
    }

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
    ) -> Option<(&[Vec<Assignment>], Screen)> {
        let incumbent_key = NodeKey::of(problem, incumbent.0).key;
        if !self.visited.contains(&incumbent_key) {
            self.start(incumbent_key, incumbent.0.to_vec(), incumbent.1);
        }
        loop {
            match &mut self.descent {
                None => {
                    let kick_now = self.kicks.is_some() && (self.kick_next || self.pool.is_empty());
                    self.kick_next = !self.kick_next;
                    if kick_now && self.kick(problem, vstar, zeta_filter, incumbent.0) {
                        continue;
                    }
                    if self.pool.is_empty() {
                        return None;
                    }
                    let (eta, key, plan) = self.pool.remove(0);
                    self.start(key, plan, eta);
                }
                Some(d) => {
                    if d.queue.is_none() {
                        d.order = worst_first(&sample_losses(problem, &d.plan));
                    }
                    let index = exchange_index(&mut self.index, self.exchanges, problem);
                    let queue = d.queue.get_or_insert_with(|| {
                        neighbours(problem, index, vstar, zeta_filter, &d.plan)
                    });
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
        let screen = Screen {
            cutoff: d.eta,
            order: d.order.clone(),
        };
        Some((&queue[start..d.next], screen))
    }

    /// Takes the outcomes of the last chunk (None: screened out, no better than the plan the
    /// descent is at): the descent moves to the best of them when it beats that plan.
    pub(super) fn take(&mut self, problem: &Problem, outcomes: &[Option<PlanOutcome>]) {
        let Some(best) = outcomes
            .iter()
            .flatten()
            .min_by(|a, b| a.cvar.total_cmp(&b.cvar))
        else {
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

    /// Starts a descent from the incumbent changed by [`KICK`] random moves, when a few tries
    /// find such a plan that no descent has visited (and whose ζ is finite, with the ζ
    /// filter). Its η is not known yet, so the descent's first chunk is the plan itself,
    /// simulated in full; `take` then moves the descent onto it.
    fn kick(
        &mut self,
        problem: &Problem,
        vstar: &[f32],
        zeta_filter: bool,
        incumbent: &[Assignment],
    ) -> bool {
        const TRIES: usize = 8;
        let Some(rng) = self.kicks.as_mut() else {
            return false;
        };
        let index = exchange_index(&mut self.index, self.exchanges, problem);
        for _ in 0..TRIES {
            let mut plan = incumbent.to_vec();
            for _ in 0..KICK {
                if let Some(moved) = random_move(problem, index, &plan, rng) {
                    plan = moved;
                }
            }
            let key = NodeKey::of(problem, &plan).key;
            if self.visited.contains(&key) {
                continue;
            }
            if zeta_filter {
                let state = gpu_rollouts::sim::nominal_schedule(problem, &plan);
                if zeta(problem, vstar, &plan, &state).is_infinite() {
                    continue;
                }
            }
            self.visited.insert(key);
            self.pool.retain(|p| p.1 != key);
            self.kicked += 1;
            self.descent = Some(Descent {
                order: Vec::new(),
                queue: Some(vec![plan.clone()]),
                plan,
                eta: f32::INFINITY,
                next: 0,
            });
            return true;
        }
        false
    }

    fn start(&mut self, key: u128, plan: Vec<Assignment>, eta: f32) {
        self.visited.insert(key);
        self.pool.retain(|p| p.1 != key);
        self.descent = Some(Descent {
            order: Vec::new(),
            plan,
            eta,
            queue: None,
            next: 0,
        });
    }
}

/// The neighbours of the complete plan `plan` (see the module's doc; exchanges only with an
/// `index`), each scheduling unlike `plan` and unlike the others, best nominal average
/// makespan first (generation order on ties).
pub(super) fn neighbours(
    problem: &Problem,
    index: Option<&GroupIndex>,
    vstar: &[f32],
    zeta_filter: bool,
    plan: &[Assignment],
) -> Vec<Vec<Assignment>> {
    let mut seen: HashSet<u128> = HashSet::new();
    seen.insert(NodeKey::of(problem, plan).key);
    // Each candidate with the index of its first change: it schedules like `plan` before it.
    let mut candidates: Vec<(usize, Vec<Assignment>)> = Vec::new();
    let mut consider = |from: usize, candidate: Vec<Assignment>| {
        if seen.insert(NodeKey::of(problem, &candidate).key) {
            candidates.push((from, candidate));
        }
    };
    // One robot swapped in one subtask's group.
    for (i, &a) in plan.iter().enumerate() {
        for g in swaps(problem, a) {
            let mut candidate = plan.to_vec();
            candidate[i].group = g;
            consider(i, candidate);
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
                consider(i.min(k), candidate);
            }
        }
    }
    // Two subtasks trade a robot each, or their whole groups.
    if let Some(index) = index {
        for i in 0..plan.len() {
            for k in i + 1..plan.len() {
                for (gi, gk) in exchanges(problem, index, plan[i], plan[k]) {
                    let mut candidate = plan.to_vec();
                    candidate[i].group = gi;
                    candidate[k].group = gk;
                    consider(i, candidate);
                }
            }
        }
    }
    // The nominal schedules of the plan's prefixes, then each candidate's from its first
    // change on (in parallel; the order of the result does not depend on it).
    let mut prefixes = Vec::with_capacity(plan.len());
    let mut state = SimState::initial(problem);
    for &a in plan {
        prefixes.push(state.clone());
        apply(problem, &mut state, a);
    }
    let nominal: Vec<Option<f32>> = candidates
        .par_iter()
        .map(|(from, candidate)| {
            let mut state = prefixes[*from].clone();
            for &a in &candidate[*from..] {
                apply(problem, &mut state, a);
            }
            let filtered = zeta_filter && zeta(problem, vstar, candidate, &state).is_infinite();
            (!filtered).then(|| average_makespan(problem, &state))
        })
        .collect();
    let mut scored: Vec<(f32, Vec<Assignment>)> = nominal
        .into_iter()
        .zip(candidates)
        .filter_map(|(value, (_, candidate))| Some((value?, candidate)))
        .collect();
    scored.sort_by(|a, b| a.0.total_cmp(&b.0));
    scored.into_iter().map(|(_, p)| p).collect()
}

/// The groups of `a`'s subtask that differ from `a`'s group by one robot swapped for another.
fn swaps(problem: &Problem, a: Assignment) -> impl Iterator<Item = u32> + '_ {
    let own = &problem.groups[a.group as usize];
    let s = &problem.subtasks[a.subtask as usize];
    (s.group_start..s.group_start + s.group_count).filter(move |&g| {
        let other = &problem.groups[g as usize];
        g != a.group
            && other.len() == own.len()
            && other.iter().filter(|n| own.contains(n)).count() + 1 == own.len()
    })
}

/// One move of the neighbourhood drawn at random (a robot swapped in one group, one subtask
/// moved, or, with an `index`, robots exchanged between two subtasks), or None when the kind
/// and place drawn allow no move.
fn random_move(
    problem: &Problem,
    index: Option<&GroupIndex>,
    plan: &[Assignment],
    rng: &mut Xoshiro256PlusPlus,
) -> Option<Vec<Assignment>> {
    let len = plan.len();
    if len == 0 {
        return None;
    }
    let kinds = if index.is_some() { 3 } else { 2 };
    let mut out = plan.to_vec();
    match rng.random_range(0..kinds) {
        0 => {
            let i = rng.random_range(0..len);
            let swaps: Vec<u32> = swaps(problem, plan[i]).collect();
            out[i].group = *swaps.get(rng.random_range(0..swaps.len().max(1)))?;
        }
        1 => {
            let (i, k) = (rng.random_range(0..len), rng.random_range(0..len));
            if i == k || !can_move(problem, plan, i, k) {
                return None;
            }
            let a = out.remove(i);
            out.insert(k, a);
        }
        _ => {
            let (i, k) = (rng.random_range(0..len), rng.random_range(0..len));
            if i == k {
                return None;
            }
            let pairs = exchanges(problem, index?, plan[i], plan[k]);
            if pairs.is_empty() {
                return None;
            }
            let (gi, gk) = pairs[rng.random_range(0..pairs.len())];
            out[i].group = gi;
            out[k].group = gk;
        }
    }
    Some(out)
}

/// The feasible (group of `a`, group of `b`) pairs that trade one robot of `a`'s group for one
/// of `b`'s (robots in both stay), then the whole groups traded, if that is feasible.
fn exchanges(
    problem: &Problem,
    index: &GroupIndex,
    a: Assignment,
    b: Assignment,
) -> Vec<(u32, u32)> {
    let (ga, gb) = (
        &problem.groups[a.group as usize],
        &problem.groups[b.group as usize],
    );
    let mut out = Vec::new();
    // `members` with robot `out_robot` replaced by `in_robot`, ascending.
    let replaced = |members: &[u32], out_robot: u32, in_robot: u32| {
        let mut m: Vec<u32> = members
            .iter()
            .map(|&n| if n == out_robot { in_robot } else { n })
            .collect();
        m.sort_unstable();
        m
    };
    for &r in ga.iter().filter(|n| !gb.contains(n)) {
        for &s in gb.iter().filter(|n| !ga.contains(n)) {
            let new_a = index.find(a.subtask, replaced(ga, r, s).into_iter());
            let new_b = index.find(b.subtask, replaced(gb, s, r).into_iter());
            if let (Some(x), Some(y)) = (new_a, new_b) {
                out.push((x, y));
            }
        }
    }
    let shared = ga.iter().filter(|n| gb.contains(n)).count();
    let one_apart = ga.len() == gb.len() && shared + 1 == ga.len();
    if ga != gb && !one_apart {
        // (Groups of one size that differ by one robot were traded above.)
        let new_a = index.find(a.subtask, gb.iter().copied());
        let new_b = index.find(b.subtask, ga.iter().copied());
        if let (Some(x), Some(y)) = (new_a, new_b) {
            out.push((x, y));
        }
    }
    out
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
    use gpu_rollouts::sim::nominal_schedule;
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
        let (mut checked, mut exchanged) = (0, 0);
        for seed in 0..24u32 {
            let problem = testgen::random_problem(seed, 8);
            let index = GroupIndex::new(&problem);
            let vstar = vec![0.0; problem.targets.len()];
            let plans = testgen::random_plans(&problem, seed, 3);
            for p in plans {
                let plan = gpu_rollouts::sim::rollout(&problem, &p);
                assert!(in_precedence_order(&problem, &plan));
                let near = neighbours(&problem, Some(&index), &vstar, true, &plan);
                // Without the index (recorded runs before exchanges): the same neighbours
                // less the exchanges.
                let without = neighbours(&problem, None, &vstar, true, &plan);
                let near_keys: HashSet<u128> =
                    near.iter().map(|n| NodeKey::of(&problem, n).key).collect();
                assert!(without.len() <= near.len());
                for n in &without {
                    assert!(near_keys.contains(&NodeKey::of(&problem, n).key));
                    let regrouped = (0..plan.len()).filter(|&i| plan[i] != n[i]).count();
                    let same_subtasks = plan.iter().zip(n).all(|(a, b)| a.subtask == b.subtask);
                    assert!(
                        !(same_subtasks && regrouped == 2),
                        "an exchange without the index"
                    );
                }
                let mut keys = HashSet::new();
                keys.insert(NodeKey::of(&problem, &plan).key);
                let mut last = f32::NEG_INFINITY;
                for n in &near {
                    assert!(in_precedence_order(&problem, n), "{n:?} from {plan:?}");
                    assert!(keys.insert(NodeKey::of(&problem, n).key), "a duplicate");
                    let value = average_makespan(&problem, &nominal_schedule(&problem, n));
                    assert!(value >= last, "not best nominal first");
                    last = value;
                    // The same order with one group changed by one robot, or two groups that
                    // trade robots, or the same assignments in another order.
                    let regrouped: Vec<usize> =
                        (0..plan.len()).filter(|&i| plan[i] != n[i]).collect();
                    let same_subtasks = plan.iter().zip(n).all(|(a, b)| a.subtask == b.subtask);
                    let members = |a: &Assignment| &problem.groups[a.group as usize];
                    if same_subtasks && regrouped.len() == 1 {
                        let (ga, gb) = (members(&plan[regrouped[0]]), members(&n[regrouped[0]]));
                        assert_eq!(ga.len(), gb.len());
                        assert_eq!(ga.iter().filter(|r| gb.contains(r)).count() + 1, ga.len());
                    } else if same_subtasks {
                        assert_eq!(regrouped.len(), 2, "{n:?} from {plan:?}");
                        let (i, k) = (regrouped[0], regrouped[1]);
                        let mut before: Vec<u32> = members(&plan[i])
                            .iter()
                            .chain(members(&plan[k]))
                            .copied()
                            .collect();
                        let mut after: Vec<u32> = members(&n[i])
                            .iter()
                            .chain(members(&n[k]))
                            .copied()
                            .collect();
                        before.sort_unstable();
                        after.sort_unstable();
                        assert_eq!(before, after, "an exchange keeps the two groups' robots");
                        exchanged += 1;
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
        assert!(exchanged > 50, "{exchanged} exchanges checked");
    }

    #[test]
    fn every_feasible_exchange_of_robots_or_groups_is_offered_unless_it_schedules_alike() {
        // Against brute force over every pair of subtasks and every pair of feasible groups.
        let mut found = 0;
        for seed in 0..12u32 {
            let problem = testgen::random_problem(seed, 6);
            let index = GroupIndex::new(&problem);
            let vstar = vec![0.0; problem.targets.len()];
            let p = &testgen::random_plans(&problem, seed, 1)[0];
            let plan = gpu_rollouts::sim::rollout(&problem, p);
            let offered: HashSet<u128> = neighbours(&problem, Some(&index), &vstar, false, &plan)
                .iter()
                .map(|n| NodeKey::of(&problem, n).key)
                .chain([NodeKey::of(&problem, &plan).key])
                .collect();
            let sorted = |mut v: Vec<u32>| {
                v.sort_unstable();
                v
            };
            for i in 0..plan.len() {
                for k in i + 1..plan.len() {
                    let (si, sk) = (
                        &problem.subtasks[plan[i].subtask as usize],
                        &problem.subtasks[plan[k].subtask as usize],
                    );
                    let (gi, gk) = (
                        &problem.groups[plan[i].group as usize],
                        &problem.groups[plan[k].group as usize],
                    );
                    let pooled = sorted(gi.iter().chain(gk).copied().collect());
                    for x in si.group_start..si.group_start + si.group_count {
                        for y in sk.group_start..sk.group_start + sk.group_count {
                            let (nx, ny) =
                                (&problem.groups[x as usize], &problem.groups[y as usize]);
                            let same_robots =
                                sorted(nx.iter().chain(ny).copied().collect()) == pooled;
                            let one_each = nx.iter().filter(|r| !gi.contains(r)).count() == 1
                                && ny.iter().filter(|r| !gk.contains(r)).count() == 1;
                            let whole = nx == gk && ny == gi;
                            if !same_robots
                                || !(one_each || whole)
                                || (x, y) == (plan[i].group, plan[k].group)
                            {
                                continue;
                            }
                            let mut traded = plan.clone();
                            traded[i].group = x;
                            traded[k].group = y;
                            let key = NodeKey::of(&problem, &traded).key;
                            assert!(offered.contains(&key), "{x},{y} at {i},{k} of {plan:?}");
                            found += 1;
                        }
                    }
                }
            }
        }
        assert!(found > 20, "{found} exchanges checked");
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
        let mut polish = Polish::new(true, None);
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
        let (chunk, screen) = chunk.expect("a chunk");
        assert!(!chunk.is_empty() && chunk.len() <= CHUNK);
        // Screened against the plan searched from, its worst samples first.
        assert_eq!(screen.cutoff, eta);
        let losses = sample_losses(&problem, &incumbent);
        let mut order = screen.order.clone();
        assert!(
            order
                .windows(2)
                .all(|w| losses[w[0] as usize] >= losses[w[1] as usize])
        );
        order.sort_unstable();
        assert_eq!(order, (0..problem.samples).collect::<Vec<u32>>());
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

    /// The chunks a polish asked for, each with its screen.
    type Chunks = Vec<(Vec<Vec<Assignment>>, Screen)>;

    /// Runs `polish` on the CPU backend from `incumbent` until `done` or it has nothing to try;
    /// returns the chunks it asked for and whether it ran out.
    fn drive(
        polish: &mut Polish,
        problem: &Problem,
        incumbent: (&[Assignment], f32),
        done: impl Fn(&Polish) -> bool,
    ) -> (Chunks, bool) {
        use gpu_rollouts::Backend;
        let vstar = vec![0.0; problem.targets.len()];
        let mut chunks = Vec::new();
        for _ in 0..2000 {
            if done(polish) {
                return (chunks, false);
            }
            let Some((chunk, screen)) = polish.next_chunk(problem, &vstar, true, incumbent) else {
                return (chunks, true);
            };
            let (chunk, screen) = (chunk.to_vec(), screen);
            let requests: Vec<gpu_rollouts::PlanRequest> = (chunk.iter())
                .map(|plan| gpu_rollouts::PlanRequest {
                    assigned: plan.clone(),
                    seed: 0,
                })
                .collect();
            let screened = gpu_rollouts::CpuBackend
                .run_screened(problem, &requests, &screen)
                .expect("a valid batch");
            let outcomes: Vec<Option<PlanOutcome>> =
                screened.into_iter().map(|s| s.outcome).collect();
            polish.take(problem, &outcomes);
            chunks.push((chunk, screen));
        }
        panic!("the polish neither finished nor ran out in 2000 chunks");
    }

    #[test]
    fn at_a_local_optimum_a_kick_starts_a_descent_a_few_random_moves_away() {
        let mut kicked = 0;
        for seed in 0..10u32 {
            let problem = testgen::random_problem(seed, 8);
            let p = &testgen::random_plans(&problem, seed, 1)[0];
            let incumbent = gpu_rollouts::sim::rollout(&problem, p);
            let eta = gpu_rollouts::sim::simulate_plan(
                &problem,
                &gpu_rollouts::PlanRequest {
                    assigned: incumbent.clone(),
                    seed: 0,
                },
            )
            .cvar;
            // Without kicks (and with no plans from the tree) the polish runs out once the
            // descents have reached a local optimum.
            let mut plain = Polish::new(true, None);
            let (_, ran_out) = drive(&mut plain, &problem, (&incumbent, eta), |_| false);
            assert!(ran_out, "seed {seed}");
            // With kicks it starts a descent from a plan a few moves away instead, unless no
            // move changes the schedule at all.
            let kick_once = |kicks: u64| {
                let mut polish = Polish::new(true, Some(kicks));
                let (chunks, ran_out) =
                    drive(&mut polish, &problem, (&incumbent, eta), |p| p.kicked > 0);
                (chunks, ran_out)
            };
            let (chunks, ran_out) = kick_once(u64::from(seed));
            if ran_out {
                continue;
            }
            // Its first chunk is the kicked plan alone, simulated in full (its η is unknown).
            let (chunk, screen) = chunks.last().expect("a chunk");
            assert_eq!(chunk.len(), 1);
            assert!(screen.cutoff.is_infinite() && screen.order.is_empty());
            let plan = &chunk[0];
            assert!(in_precedence_order(&problem, plan), "seed {seed}");
            for a in plan {
                let s = &problem.subtasks[a.subtask as usize];
                assert!((s.group_start..s.group_start + s.group_count).contains(&a.group));
            }
            assert_ne!(
                NodeKey::of(&problem, plan).key,
                NodeKey::of(&problem, &incumbent).key
            );
            // The same seed kicks the same way.
            assert_eq!(kick_once(u64::from(seed)).0, chunks, "seed {seed}");
            kicked += 1;
        }
        assert!(kicked >= 5, "only {kicked} problems kicked");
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
            let index = GroupIndex::new(&problem);
            let offered: HashSet<u128> = neighbours(&problem, Some(&index), &vstar, false, &plan)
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
