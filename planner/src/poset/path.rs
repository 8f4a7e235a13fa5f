//! Accepting paths of an automaton, simplest first.
//!
//! A path is a sequence of letters from the initial state to the accepting sink that visits no
//! state twice. On each edge only its *minimal* letters are tried: those with the fewest
//! propositions (and, when that is the empty letter, also the smallest non-empty ones, since an
//! empty letter cannot be executed as a subtask). Paths come out ordered by
//! (propositions beyond the first in each subtask, subtasks, propositions, letters), then by
//! proposition index, so `F a & F b` yields `{a}{b}` before `{b}{a}` and both before `{a,b}`.

use std::cmp::Reverse;
use std::collections::BinaryHeap;

use crate::ltl::{Dfa, Letter};

/// How many letters of one size are tried per edge.
const LETTERS_PER_EDGE: usize = 4;
/// How many partial paths the search may expand.
const MAX_EXPANSIONS: usize = 20_000;

/// Lexicographic cost of a (partial) path; extending a path never lowers it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Default)]
struct Cost {
    joint_extra: usize,
    subtasks: usize,
    propositions: usize,
    letters: usize,
}

impl Cost {
    /// Componentwise sum (lexicographic order is preserved by adding).
    fn plus(self, other: Cost) -> Cost {
        Cost {
            joint_extra: self.joint_extra + other.joint_extra,
            subtasks: self.subtasks + other.subtasks,
            propositions: self.propositions + other.propositions,
            letters: self.letters + other.letters,
        }
    }

    fn add(self, letter: Letter) -> Cost {
        Cost {
            joint_extra: self.joint_extra + letter.len().saturating_sub(1),
            subtasks: self.subtasks + usize::from(!letter.is_empty()),
            propositions: self.propositions + letter.len(),
            letters: self.letters + 1,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
struct Partial {
    /// `cost` plus the cheapest completion from the last state (the A* priority).
    priority: Cost,
    letters: Vec<Letter>,
    cost: Cost,
    states: Vec<usize>,
}

/// The letters tried on the edge `from → to`. The automaton lists letters over the
/// propositions `from` reads; when the empty letter is among the smallest, the smallest
/// non-empty ones are added too, including single propositions `from` does not read (any
/// letter works there, and a subtask must make something true).
fn edge_letters(dfa: &Dfa, from: usize, to: usize) -> Vec<Letter> {
    let mut letters = dfa.letters_between(from, to);
    letters.sort_by_key(|l| (l.len(), l.bits()));
    let mut chosen = smallest(&letters);
    if chosen.first().is_some_and(|l| l.is_empty()) {
        let care = dfa.states().get(from).map(|s| s.care()).unwrap_or_default();
        let mut non_empty: Vec<Letter> =
            letters.iter().copied().filter(|l| !l.is_empty()).collect();
        non_empty.extend(
            (0..dfa.propositions().len())
                .filter(|p| !care.contains(p))
                .map(|p| Letter::EMPTY.with(p)),
        );
        non_empty.sort_by_key(|l| (l.len(), l.bits()));
        chosen.extend(smallest(&non_empty));
    }
    chosen
}

/// The first letters of sorted `pool` that share the smallest size (at most a few).
fn smallest(pool: &[Letter]) -> Vec<Letter> {
    let size = pool.first().map(|l| l.len());
    pool.iter()
        .copied()
        .take_while(|l| Some(l.len()) == size)
        .take(LETTERS_PER_EDGE)
        .collect()
}

/// The cheapest cost from each state to the accepting sink over the tried letters (`None`
/// where unreachable): the exact, hence consistent, A* heuristic. Bellman–Ford on the small
/// automaton graph.
fn cost_to_accept(dfa: &Dfa) -> Vec<Option<Cost>> {
    let n = dfa.states().len();
    let mut best: Vec<Option<Cost>> = (0..n)
        .map(|s| dfa.is_accepting(s).then(Cost::default))
        .collect();
    let edges: Vec<(usize, usize, Cost)> = (0..n)
        .flat_map(|from| successors(dfa, from).into_iter().map(move |to| (from, to)))
        .filter(|&(from, to)| from != to)
        .filter_map(|(from, to)| {
            let cheapest = edge_letters(dfa, from, to)
                .into_iter()
                .map(|l| Cost::default().add(l))
                .min()?;
            Some((from, to, cheapest))
        })
        .collect();
    for _ in 0..n {
        let mut changed = false;
        for &(from, to, cost) in &edges {
            let Some(rest) = best[to] else { continue };
            let through = cost.plus(rest);
            if best[from].is_none_or(|current| through < current) {
                best[from] = Some(through);
                changed = true;
            }
        }
        if !changed {
            break;
        }
    }
    best
}

/// Up to `limit` accepting paths with at most `max_subtasks` non-empty letters, simplest first
/// (A* over partial paths; ties broken by the letter sequence, which walks depth-first).
pub(crate) fn accepting_paths(dfa: &Dfa, max_subtasks: usize, limit: usize) -> Vec<Vec<Letter>> {
    let remaining = cost_to_accept(dfa);
    let mut found = Vec::new();
    let mut heap = BinaryHeap::new();
    if let Some(Some(estimate)) = remaining.get(dfa.initial()) {
        heap.push(Reverse(Partial {
            priority: *estimate,
            cost: Cost::default(),
            letters: Vec::new(),
            states: vec![dfa.initial()],
        }));
    }
    let mut expansions = 0;
    while let Some(Reverse(partial)) = heap.pop() {
        let Some(&here) = partial.states.last() else {
            continue;
        };
        if dfa.is_accepting(here) {
            found.push(partial.letters);
            if found.len() >= limit {
                break;
            }
            continue;
        }
        expansions += 1;
        if expansions > MAX_EXPANSIONS {
            break;
        }
        for next in successors(dfa, here) {
            let Some(Some(rest)) = remaining.get(next) else {
                continue;
            };
            if partial.states.contains(&next) {
                continue;
            }
            for letter in edge_letters(dfa, here, next) {
                let cost = partial.cost.add(letter);
                if cost.subtasks + rest.subtasks > max_subtasks {
                    continue;
                }
                let mut extended = partial.clone();
                extended.priority = cost.plus(*rest);
                extended.cost = cost;
                extended.letters.push(letter);
                extended.states.push(next);
                heap.push(Reverse(extended));
            }
        }
    }
    found
}

/// Distinct targets of `state`, excluding the rejecting sink.
fn successors(dfa: &Dfa, state: usize) -> Vec<usize> {
    let mut targets = dfa.successors(state);
    targets.retain(|&t| !dfa.is_rejecting(t));
    targets
}
