//! Relations across tasks: keeping one task's forbidden propositions out of its way.
//!
//! A task such as `(!film_d U monitor_d) & F film_d` forbids `film_d` until `monitor_d` holds.
//! Its own R-poset orders its own `film_d` after `monitor_d`, but the team's word is one word
//! for all tasks (paper Sec. II): another task's `F film_d`, done first, falsifies it. Such a
//! *foreign* subtask (one of another task that makes true a proposition this *host* task's
//! formula negates) needs relations to the host's subtasks.
//!
//! [`guard_candidates`] proposes them, best first:
//! 1. **As its twin.** A foreign subtask with the same propositions as a host subtask takes that
//!    subtask's relations (its predecessors precede it, it precedes its successors, it excludes
//!    what that subtask excludes). Offered only when the exhaustive schedule check
//!    ([`super::verify`]) proves the host's formula still holds with the foreign subtasks in.
//! 2. **After the host.** Every fresh foreign subtask starts once every host subtask has ended.
//!    Once its subtasks have all ended the host's word is a good prefix, which no later letter
//!    can undo, so this is always safe; it is the fallback.
//!
//! The caller picks the first candidate that keeps the team's precedence acyclic.

use crate::ltl::{CoSafe, Dfa, Letter, PropSet};

use super::verify::{Mode, Relations, guarantees};

/// Most subtasks (host and foreign together) for which the twin candidate is verified; the
/// check is exponential in it. Beyond it only the after-the-host candidate is offered.
pub const MAX_GUARDED: usize = 11;

/// One host task and the foreign subtasks around it, in local indices: the host's subtasks are
/// `0..own.len()`, foreign subtask `k` is `own.len() + k`.
#[derive(Debug, Clone)]
pub struct GuardProblem<'a> {
    /// The host task's formula.
    pub formula: &'a CoSafe,
    /// The propositions of each host subtask.
    pub own: Vec<Vec<String>>,
    /// The propositions of each foreign subtask (already guarded ones and fresh ones).
    pub foreign: Vec<Vec<String>>,
    /// Precedence pairs `(i, j)` already in force among these subtasks.
    pub precedence: Vec<(usize, usize)>,
    /// Exclusion pairs already in force among these subtasks.
    pub exclusion: Vec<(usize, usize)>,
    /// Local indices of the foreign subtasks that still need relations.
    pub fresh: Vec<usize>,
    /// Per local index: whether the subtask has started (nothing may be made to precede it).
    pub started: Vec<bool>,
}

/// Relations to add, in local indices.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Guard {
    /// Precedence pairs `(earlier, later)`.
    pub precedence: Vec<(usize, usize)>,
    /// Exclusion pairs.
    pub exclusion: Vec<(usize, usize)>,
}

/// The candidate relation sets for `problem`, best first (see the [module docs](self)); the
/// last is always the after-the-host one. `Err` carries the automaton error of the formula.
pub fn guard_candidates(
    problem: &GuardProblem<'_>,
) -> Result<Vec<Guard>, crate::ltl::AutomatonError> {
    let mut candidates = Vec::new();
    let total = problem.own.len() + problem.foreign.len();
    if total <= MAX_GUARDED {
        let dfa = problem.formula.automaton()?;
        if let Some(twin) = as_twins(problem)
            && verified(&dfa, problem, &twin)
        {
            candidates.push(twin);
        }
    }
    candidates.push(after_host(problem));
    Ok(candidates)
}

/// Each fresh foreign subtask copies the relations of the host subtask with its propositions;
/// `None` when one has no twin or would have to precede a started subtask.
fn as_twins(problem: &GuardProblem<'_>) -> Option<Guard> {
    let own = problem.own.len();
    let mut guard = Guard::default();
    for &f in &problem.fresh {
        let props = sorted(&problem.foreign[f - own]);
        let twin = (0..own).find(|&b| sorted(&problem.own[b]) == props)?;
        for &(i, j) in &problem.precedence {
            if j == twin && i < own {
                guard.precedence.push((i, f));
            }
            if i == twin && j < own {
                if problem.started[j] {
                    return None;
                }
                guard.precedence.push((f, j));
            }
        }
        for &(i, j) in &problem.exclusion {
            if i == twin && j < own {
                guard.exclusion.push((f, j));
            } else if j == twin && i < own {
                guard.exclusion.push((i, f));
            }
        }
    }
    Some(guard)
}

/// Every fresh foreign subtask starts after every host subtask has ended.
fn after_host(problem: &GuardProblem<'_>) -> Guard {
    let own = problem.own.len();
    let mut guard = Guard::default();
    for &f in &problem.fresh {
        for b in 0..own {
            guard.precedence.push((b, f));
            guard.exclusion.push((b, f));
        }
    }
    guard
}

/// Whether every schedule of host and foreign subtasks under the relations in force plus
/// `guard` satisfies the host's formula, with other activity interleaved.
fn verified(dfa: &Dfa, problem: &GuardProblem<'_>, guard: &Guard) -> bool {
    let letters: Vec<Letter> = problem
        .own
        .iter()
        .chain(&problem.foreign)
        .map(|props| dfa.letter(&props.iter().cloned().collect::<PropSet>()))
        .collect();
    let n = letters.len();
    let mut relations = Relations {
        preds: vec![0; n],
        excl: vec![0; n],
    };
    for &(i, j) in problem.precedence.iter().chain(&guard.precedence) {
        relations.set_precedence(i, j, true);
    }
    for &(i, j) in problem.exclusion.iter().chain(&guard.exclusion) {
        relations.set_exclusion(i, j, true);
    }
    guarantees(dfa, &letters, &relations, Mode::Interleaved)
}

fn sorted(props: &[String]) -> Vec<&str> {
    let mut v: Vec<&str> = props.iter().map(String::as_str).collect();
    v.sort_unstable();
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    fn problem<'a>(
        formula: &'a CoSafe,
        own: &[&str],
        precedence: &[(usize, usize)],
        exclusion: &[(usize, usize)],
        foreign: &[&str],
    ) -> GuardProblem<'a> {
        let n = own.len() + foreign.len();
        GuardProblem {
            formula,
            own: own.iter().map(|p| vec![p.to_string()]).collect(),
            foreign: foreign.iter().map(|p| vec![p.to_string()]).collect(),
            precedence: precedence.to_vec(),
            exclusion: exclusion.to_vec(),
            fresh: (own.len()..n).collect(),
            started: vec![false; n],
        }
    }

    #[test]
    fn a_foreign_film_follows_the_monitor_as_the_hosts_own_film_does() {
        let formula: CoSafe = "(!film_d U monitor_d) & F film_d".parse().unwrap();
        let p = problem(
            &formula,
            &["monitor_d", "film_d"],
            &[(0, 1)],
            &[],
            &["film_d"],
        );
        let candidates = guard_candidates(&p).unwrap();
        assert_eq!(
            candidates[0],
            Guard {
                precedence: vec![(0, 2)],
                exclusion: vec![],
            }
        );
        assert_eq!(candidates.last().unwrap(), &after_host(&p));
    }

    #[test]
    fn a_foreign_subtask_without_a_twin_waits_for_the_host() {
        let formula: CoSafe = "!film_d U monitor_d".parse().unwrap();
        let p = problem(&formula, &["monitor_d"], &[], &[], &["film_d"]);
        let candidates = guard_candidates(&p).unwrap();
        assert_eq!(
            candidates,
            vec![Guard {
                precedence: vec![(0, 1)],
                exclusion: vec![(0, 1)],
            }]
        );
        // The fallback is what the verifier accepts.
        let dfa = formula.automaton().unwrap();
        assert!(verified(&dfa, &p, &candidates[0]));
        assert!(!verified(&dfa, &p, &Guard::default()));
    }

    #[test]
    fn a_twin_that_must_precede_a_started_subtask_is_not_offered() {
        let formula: CoSafe = "(!film_a U monitor_a) & F (film_a & F scan_a)"
            .parse()
            .unwrap();
        let mut p = problem(
            &formula,
            &["monitor_a", "film_a", "scan_a"],
            &[(0, 1), (0, 2), (1, 2)],
            &[],
            &["film_a"],
        );
        p.started[2] = true;
        let candidates = guard_candidates(&p).unwrap();
        assert_eq!(candidates, vec![after_host(&p)]);
    }
}
