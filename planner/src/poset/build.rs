//! From an automaton to one verified R-poset: pick an accepting path, make its letters the
//! subtasks, then find a minimal set of relations under which every schedule is accepted.

use crate::ltl::{Dfa, Letter};

use super::path::accepting_paths;
use super::verify::{Mode, Relations, guarantees};
use super::{Guarantee, MAX_SUBTASKS};

/// How many accepting paths are tried before giving up.
const MAX_PATHS: usize = 64;

/// The chosen subtasks (as letters of the automaton) and their relations.
#[derive(Debug, Clone)]
pub(crate) struct Chosen {
    pub letters: Vec<Letter>,
    pub relations: Relations,
    pub guarantee: Guarantee,
}

/// Why no poset was chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Refusal {
    Unsatisfiable,
    TooManySubtasks,
    NoGuarantee,
}

/// Tries the simplest accepting paths in order, first for the interleaved guarantee, then for
/// the alone one; the first path with a sufficient set of relations wins.
pub(crate) fn choose(dfa: &Dfa) -> Result<Chosen, Refusal> {
    if dfa.is_accepting(dfa.initial()) {
        return Ok(Chosen {
            letters: Vec::new(),
            relations: Relations::sequence(0),
            guarantee: Guarantee::Interleaved,
        });
    }
    if dfa.accepting_state().is_none() {
        return Err(Refusal::Unsatisfiable);
    }
    let paths = accepting_paths(dfa, MAX_SUBTASKS, MAX_PATHS);
    if paths.is_empty() {
        return Err(Refusal::TooManySubtasks);
    }
    for (mode, guarantee) in [
        (Mode::Interleaved, Guarantee::Interleaved),
        (Mode::Alone, Guarantee::Alone),
    ] {
        for path in &paths {
            let letters: Vec<Letter> = path.iter().copied().filter(|l| !l.is_empty()).collect();
            if let Some(relations) = minimal_relations(dfa, &letters, mode) {
                return Ok(Chosen {
                    letters,
                    relations,
                    guarantee,
                });
            }
        }
    }
    Err(Refusal::NoGuarantee)
}

/// Starts from the strict sequence (every pair ordered and exclusive); if that is accepted in
/// every schedule, drops relations one at a time while the guarantee survives — long-range
/// precedences first, then exclusions — and closes precedence transitively.
fn minimal_relations(dfa: &Dfa, letters: &[Letter], mode: Mode) -> Option<Relations> {
    let n = letters.len();
    let mut relations = Relations::sequence(n);
    if !guarantees(dfa, letters, &relations, mode) {
        return None;
    }
    for (i, j) in pairs_long_first(n) {
        relations.set_precedence(i, j, false);
        if !guarantees(dfa, letters, &relations, mode) {
            relations.set_precedence(i, j, true);
        }
    }
    for (i, j) in pairs_long_first(n) {
        relations.set_exclusion(i, j, false);
        if !guarantees(dfa, letters, &relations, mode) {
            relations.set_exclusion(i, j, true);
        }
    }
    relations.close_precedence();
    Some(relations)
}

/// All `(i, j)` with `i < j < n`, farthest apart first.
fn pairs_long_first(n: usize) -> Vec<(usize, usize)> {
    let mut pairs: Vec<(usize, usize)> = (0..n).flat_map(|j| (0..j).map(move |i| (i, j))).collect();
    pairs.sort_by_key(|&(i, j)| (std::cmp::Reverse(j - i), i));
    pairs
}
