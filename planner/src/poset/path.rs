//! Accepting paths of an automaton, simplest first.
//!
//! A path is a sequence of letters from the initial state to the accepting sink that visits no
//! state twice. On each edge only its *minimal* letters are tried: those with the fewest
//! propositions (and, when that is the empty letter, also the smallest non-empty ones, since an
//! empty letter cannot be executed as a subtask). Paths come out ordered by
//! (subtasks with more than one proposition, subtasks, propositions, letters), then by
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
    joint_subtasks: usize,
    subtasks: usize,
    propositions: usize,
    letters: usize,
}

impl Cost {
    fn add(self, letter: Letter) -> Cost {
        Cost {
            joint_subtasks: self.joint_subtasks + usize::from(letter.len() > 1),
            subtasks: self.subtasks + usize::from(!letter.is_empty()),
            propositions: self.propositions + letter.len(),
            letters: self.letters + 1,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
struct Partial {
    cost: Cost,
    letters: Vec<Letter>,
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

/// Up to `limit` accepting paths with at most `max_subtasks` non-empty letters, simplest first.
pub(crate) fn accepting_paths(dfa: &Dfa, max_subtasks: usize, limit: usize) -> Vec<Vec<Letter>> {
    let mut found = Vec::new();
    let mut heap = BinaryHeap::new();
    heap.push(Reverse(Partial {
        cost: Cost::default(),
        letters: Vec::new(),
        states: vec![dfa.initial()],
    }));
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
            if partial.states.contains(&next) {
                continue;
            }
            for letter in edge_letters(dfa, here, next) {
                let cost = partial.cost.add(letter);
                if cost.subtasks > max_subtasks {
                    continue;
                }
                let mut extended = partial.clone();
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
