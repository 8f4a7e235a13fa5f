//! Exhaustive check that every schedule respecting a set of relations induces an accepted word.
//!
//! A schedule is abstracted to the order of its start and end instants (ties included), which is
//! all that the induced word depends on. The search walks these orders one event at a time:
//! at each instant some running subtasks end, then some subtasks start (each only once all its
//! predecessors have started, possibly at the same instant), then time passes and the letter of
//! the subtasks now running is read — unless two mutually exclusive subtasks run together, in
//! which case the order is not a schedule at all. A subtask that starts at an instant cannot
//! end at it (durations are positive). Situations are memoized, so the work is at most
//! `3^n · 3 · |states|` situations with `n + 1` moves each.

use std::collections::HashSet;

use crate::ltl::{Dfa, Letter};

/// Which words the check ranges over.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Mode {
    /// The subtasks alone: the word starts at the first start and has a letter per interval
    /// between consecutive instants.
    Alone,
    /// As `Alone`, plus any activity elsewhere: any letter may repeat (other instants split an
    /// interval) and empty letters may come first (other activity before the first start).
    Interleaved,
}

/// Precedence and mutual exclusion as bitmasks over subtask indices.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct Relations {
    /// `preds[j]` has bit `i` when `i ≼ j`: `j` may not start before `i` starts.
    pub preds: Vec<u32>,
    /// `excl[i]` has bit `j` when `i ≠ j`: the two never run at the same time.
    pub excl: Vec<u32>,
}

impl Relations {
    /// Every earlier subtask precedes and excludes every later one: a strict sequence.
    pub(crate) fn sequence(n: usize) -> Self {
        let all = (1u32 << n) - 1;
        Relations {
            preds: (0..n).map(|j| (1u32 << j) - 1).collect(),
            excl: (0..n).map(|i| all & !(1 << i)).collect(),
        }
    }

    pub(crate) fn set_precedence(&mut self, i: usize, j: usize, on: bool) {
        set_bit(&mut self.preds[j], i, on);
    }

    pub(crate) fn set_exclusion(&mut self, i: usize, j: usize, on: bool) {
        set_bit(&mut self.excl[i], j, on);
        set_bit(&mut self.excl[j], i, on);
    }

    /// Adds every precedence implied by transitivity (predecessors always come earlier in the
    /// path, so one ascending pass suffices).
    pub(crate) fn close_precedence(&mut self) {
        for j in 0..self.preds.len() {
            let inherited = bits(self.preds[j]).fold(0, |acc, i| acc | self.preds[i]);
            self.preds[j] |= inherited;
        }
    }

    fn conflict(&self, running: u32) -> bool {
        bits(running).any(|i| self.excl[i] & running != 0)
    }
}

fn set_bit(word: &mut u32, bit: usize, on: bool) {
    if on {
        *word |= 1 << bit;
    } else {
        *word &= !(1 << bit);
    }
}

/// Indices of the set bits.
pub(crate) fn bits(word: u32) -> impl Iterator<Item = usize> {
    (0..32).filter(move |&i| word & (1 << i) != 0)
}

/// Where the current instant is: nothing happened yet, some subtasks ended, some started.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
enum Phase {
    Fresh,
    Ending,
    Starting,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
struct Situation {
    started: u32,
    done: u32,
    phase: Phase,
    state: usize,
}

/// Whether every schedule of subtasks with these `letters` that respects `relations` drives
/// `dfa` into acceptance by the time the last subtask ends.
pub(crate) fn guarantees(dfa: &Dfa, letters: &[Letter], relations: &Relations, mode: Mode) -> bool {
    let all = (1u32 << letters.len()) - 1;
    let mut seen = HashSet::new();
    let mut stack = vec![Situation {
        started: 0,
        done: 0,
        phase: Phase::Fresh,
        state: dfa.initial(),
    }];
    while let Some(situation) = stack.pop() {
        if !seen.insert(situation) {
            continue;
        }
        if situation.done == all {
            if !dfa.is_accepting(situation.state) {
                return false;
            }
            continue;
        }
        if dfa.is_rejecting(situation.state) {
            // Finishing the remaining subtasks one by one is always a valid schedule.
            return false;
        }
        if !dfa.is_accepting(situation.state) {
            push_moves(dfa, letters, relations, mode, situation, &mut stack);
        }
    }
    true
}

fn push_moves(
    dfa: &Dfa,
    letters: &[Letter],
    relations: &Relations,
    mode: Mode,
    s: Situation,
    stack: &mut Vec<Situation>,
) {
    let running = s.started & !s.done;
    if s.phase != Phase::Starting {
        for i in bits(running) {
            stack.push(Situation {
                done: s.done | 1 << i,
                phase: Phase::Ending,
                ..s
            });
        }
    }
    for i in 0..letters.len() {
        let idle = s.started & (1 << i) == 0;
        if idle && relations.preds[i] & !s.started == 0 {
            stack.push(Situation {
                started: s.started | 1 << i,
                phase: Phase::Starting,
                ..s
            });
        }
    }
    let may_read = s.phase != Phase::Fresh || mode == Mode::Interleaved;
    if may_read && !relations.conflict(running) {
        let letter = bits(running).fold(Letter::EMPTY, |acc, i| acc.union(letters[i]));
        stack.push(Situation {
            phase: Phase::Fresh,
            state: dfa.step(s.state, letter),
            ..s
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sequence_orders_and_separates_every_pair() {
        let r = Relations::sequence(3);
        assert_eq!(r.preds, [0b000, 0b001, 0b011]);
        assert_eq!(r.excl, [0b110, 0b101, 0b011]);
        assert!(r.conflict(0b011));
        assert!(!r.conflict(0b100));
    }

    #[test]
    fn closure_adds_implied_precedence() {
        let mut r = Relations {
            preds: vec![0, 0b001, 0b010],
            excl: vec![0; 3],
        };
        r.close_precedence();
        assert_eq!(r.preds, [0, 0b001, 0b011]);
    }
}
