//! R-posets: relaxed partially ordered sets of subtasks (paper Definition 1).
//!
//! An R-poset `(Ω, ≼, ≠)` of a task has subtasks `Ω`, each a set of propositions to make true
//! together (usually one, `<collaboration>_<target>`); a precedence `ω1 ≼ ω2` (ω2 may not
//! *start* before ω1 starts; starting at the same instant is allowed); and a mutual exclusion
//! `ω1 ≠ ω2` (the two never run at the same time). A precedence plus an exclusion on the same
//! pair therefore means ω1 ends before ω2 starts.
//!
//! # How one is chosen ([`RPoset::for_formula`])
//!
//! As in the authors' group, a poset comes from one accepting path of the task's automaton:
//! each non-empty letter of the path is one subtask. The paths are tried simplest first — fewest
//! propositions that must hold *together* (beyond the first of each subtask), then fewest
//! subtasks, fewest propositions, shortest, then by proposition order — so `F a & F b` gives
//! the two subtasks `a`, `b` rather than one joint `{a, b}`.
//! `F (a & b)` can only be done jointly and gives one subtask with `props = [a, b]`.
//!
//! Instead of guessing the relations from swapped words, they are *verified*: starting from
//! the strict sequence (every pair ordered and exclusive), relations are dropped one at a time
//! as long as an exhaustive search over every ordering of start and end instants (ties
//! included) still finds each induced word ([`trace_word`]) accepted. The result is a minimal
//! set of relations that guarantees the task; for the paper's
//! `F (monitor_a & !film_a & F film_a)` that is `monitor_a ≼ film_a` and
//! `monitor_a ≠ film_a`. Precedence is stored transitively closed.
//!
//! The guarantee is first sought for [`Guarantee::Interleaved`] words (other tasks' activity
//! interleaved) and, failing that on every candidate path, for [`Guarantee::Alone`]. Formulas
//! that pin exact steps, e.g. `X a` or `a & X b`, have no R-poset: no relation between
//! start times can force a letter to come exactly next; they are refused with
//! [`PosetError::NoGuaranteedPoset`].
//!
//! Tasks share one word, so a subtask of one task may falsify another whose formula negates
//! its proposition; [`guard_candidates`] finds the relations across tasks that prevent it
//! (used by [`crate::mission::Mission::release`]).

mod build;
mod cross;
mod path;
mod trace;
mod verify;

use std::fmt;

use thiserror::Error;

use crate::ltl::{AutomatonError, CoSafe, Dfa};

pub use cross::{Guard, GuardProblem, MAX_GUARDED, guard_candidates};
pub use trace::{
    TraceEntry, check_released, check_trace, check_trace_with, trace_word, trace_word_from,
};

/// Most subtasks in the poset of one task (the verification is exponential in it).
pub const MAX_SUBTASKS: usize = 8;

/// Why no R-poset (or induced word) could be produced.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum PosetError {
    /// The task's automaton could not be built.
    #[error("task {task} (`{formula}`): {source}")]
    Automaton {
        /// Index of the task.
        task: usize,
        /// The task formula.
        formula: String,
        /// The automaton error.
        source: AutomatonError,
    },
    /// No finite word satisfies the task.
    #[error("task {task} (`{formula}`) is unsatisfiable: no word is a good prefix")]
    Unsatisfiable {
        /// Index of the task.
        task: usize,
        /// The task formula.
        formula: String,
    },
    /// Every accepting path needs more than [`MAX_SUBTASKS`] subtasks.
    #[error(
        "task {task} (`{formula}`) needs more than {limit} subtasks; split it into several tasks"
    )]
    TooManySubtasks {
        /// Index of the task.
        task: usize,
        /// The task formula.
        formula: String,
        /// [`MAX_SUBTASKS`].
        limit: usize,
    },
    /// No accepting path with at most [`MAX_SUBTASKS`] subtasks has relations under which every
    /// schedule satisfies the task (typically `X` without an enclosing `F`).
    #[error(
        "task {task} (`{formula}`): no R-poset with at most {limit} subtasks guarantees it \
         (formulas that pin exact steps with 'X' cannot be scheduled by start-time order)"
    )]
    NoGuaranteedPoset {
        /// Index of the task.
        task: usize,
        /// The task formula.
        formula: String,
        /// [`MAX_SUBTASKS`].
        limit: usize,
    },
    /// A trace entry does not have `start < end`, both finite.
    #[error("trace entry {index}: interval [{start}, {end}) is empty or not finite")]
    InvalidInterval {
        /// Position of the entry in the trace.
        index: usize,
        /// Its start.
        start: f64,
        /// Its end.
        end: f64,
    },
}

/// What the poset promises about schedules that respect it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Guarantee {
    /// Every schedule respecting ≼ and ≠ gives an accepted induced word, even with other
    /// activity interleaved: other subtasks may start or end at any time (splitting letters,
    /// adding empty letters before and between) and may add propositions the formula does not
    /// negate. For a team: every task has it and no subtask of one task carries a proposition
    /// that another task's formula negates.
    Interleaved,
    /// Every schedule respecting ≼ and ≠ of these subtasks *alone* gives an accepted word
    /// (e.g. `a U b`, which needs `b` in the very first letter).
    Alone,
    /// A team poset without either guarantee (some task is only `Alone`, or one task's
    /// subtask makes true a proposition another task negates).
    NotGuaranteed,
}

/// One unit of progress: make `props` true together, for task `task`.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct Subtask {
    /// Index in [`RPoset::subtasks`].
    pub id: usize,
    /// The propositions to make true together, sorted; usually exactly one.
    pub props: Vec<String>,
    /// Index of the task (conjunct) the subtask came from.
    pub task: usize,
}

impl Subtask {
    /// The proposition when there is exactly one.
    pub fn proposition(&self) -> Option<&str> {
        match self.props.as_slice() {
            [only] => Some(only),
            _ => None,
        }
    }

    /// The propositions joined by ` & `.
    pub fn label(&self) -> String {
        self.props.join(" & ")
    }
}

/// An R-poset `(Ω, ≼, ≠)` (see the [module docs](self)).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RPoset {
    /// The subtasks `Ω`; `subtasks[i].id == i`.
    pub subtasks: Vec<Subtask>,
    /// Pairs `(i, j)` with `i ≼ j`, transitively closed, sorted.
    pub precedence: Vec<(usize, usize)>,
    /// Pairs `(i, j)`, `i < j`, with `i ≠ j`, sorted.
    pub exclusion: Vec<(usize, usize)>,
    /// What schedules respecting the relations are promised.
    pub guarantee: Guarantee,
}

/// Splits `<collaboration>_<target>` using the known collaboration names: the longest name
/// followed by `_` and a non-empty rest wins (`monitor_x_a` with `monitor` and `monitor_x`
/// known gives `("monitor_x", "a")`).
pub fn split_proposition<'a>(
    proposition: &'a str,
    collaborations: &[&str],
) -> Option<(&'a str, &'a str)> {
    collaborations
        .iter()
        .filter(|name| {
            proposition.len() > name.len() + 1
                && proposition.starts_with(*name)
                && proposition.as_bytes().get(name.len()) == Some(&b'_')
        })
        .max_by_key(|name| name.len())
        .map(|name| (&proposition[..name.len()], &proposition[name.len() + 1..]))
}

impl RPoset {
    /// The R-poset of one task; its subtasks get `task` as their task index.
    pub fn for_formula(formula: &CoSafe, task: usize) -> Result<Self, PosetError> {
        let describe = || formula.to_string();
        let dfa = formula
            .automaton()
            .map_err(|source| PosetError::Automaton {
                task,
                formula: describe(),
                source,
            })?;
        Self::for_automaton(&dfa, task).map_err(|refusal| match refusal {
            build::Refusal::Unsatisfiable => PosetError::Unsatisfiable {
                task,
                formula: describe(),
            },
            build::Refusal::TooManySubtasks => PosetError::TooManySubtasks {
                task,
                formula: describe(),
                limit: MAX_SUBTASKS,
            },
            build::Refusal::NoGuarantee => PosetError::NoGuaranteedPoset {
                task,
                formula: describe(),
                limit: MAX_SUBTASKS,
            },
        })
    }

    fn for_automaton(dfa: &Dfa, task: usize) -> Result<Self, build::Refusal> {
        let chosen = build::choose(dfa)?;
        let names = dfa.propositions();
        let subtasks = chosen
            .letters
            .iter()
            .enumerate()
            .map(|(id, letter)| Subtask {
                id,
                props: letter
                    .indices()
                    .filter_map(|p| names.get(p).cloned())
                    .collect(),
                task,
            })
            .collect();
        let n = chosen.letters.len();
        let pairs = |matrix: &[u32]| -> Vec<(usize, usize)> {
            (0..n)
                .flat_map(|j| (0..j).map(move |i| (i, j)))
                .filter(|&(i, j)| matrix[j] & (1 << i) != 0)
                .collect()
        };
        let mut precedence = pairs(&chosen.relations.preds);
        let mut exclusion = pairs(&chosen.relations.excl);
        precedence.sort_unstable();
        exclusion.sort_unstable();
        Ok(RPoset {
            subtasks,
            precedence,
            exclusion,
            guarantee: chosen.guarantee,
        })
    }

    /// The team poset of a conjunction of tasks: the per-task posets side by side (ids
    /// renumbered in task order, no relations across tasks). Its guarantee is the single task's
    /// for one task; for several it is [`Guarantee::Interleaved`] when every task has it and no
    /// subtask makes true a proposition that another task's formula negates, else
    /// [`Guarantee::NotGuaranteed`].
    pub fn team(tasks: &[CoSafe]) -> Result<Self, PosetError> {
        let mut team = RPoset {
            subtasks: Vec::new(),
            precedence: Vec::new(),
            exclusion: Vec::new(),
            guarantee: Guarantee::Interleaved,
        };
        let mut guarantees = Vec::new();
        for (task, formula) in tasks.iter().enumerate() {
            let poset = RPoset::for_formula(formula, task)?;
            guarantees.push(poset.guarantee);
            team.append(poset);
        }
        team.guarantee = match guarantees.as_slice() {
            [only] => *only,
            _ if guarantees.iter().all(|&g| g == Guarantee::Interleaved)
                && !team.has_cross_negation(tasks) =>
            {
                Guarantee::Interleaved
            }
            _ => Guarantee::NotGuaranteed,
        };
        Ok(team)
    }

    fn append(&mut self, poset: RPoset) {
        let offset = self.subtasks.len();
        self.subtasks
            .extend(poset.subtasks.into_iter().map(|s| Subtask {
                id: s.id + offset,
                ..s
            }));
        let shift = |(i, j): (usize, usize)| (i + offset, j + offset);
        self.precedence
            .extend(poset.precedence.into_iter().map(shift));
        self.exclusion
            .extend(poset.exclusion.into_iter().map(shift));
    }

    /// Whether some subtask makes true a proposition negated by another task's formula.
    fn has_cross_negation(&self, tasks: &[CoSafe]) -> bool {
        let negated: Vec<Vec<String>> = tasks.iter().map(CoSafe::negated_propositions).collect();
        self.subtasks.iter().any(|subtask| {
            negated.iter().enumerate().any(|(task, props)| {
                task != subtask.task && subtask.props.iter().any(|p| props.contains(p))
            })
        })
    }

    /// Number of subtasks.
    pub fn len(&self) -> usize {
        self.subtasks.len()
    }

    /// Whether there are no subtasks (the task is already satisfied).
    pub fn is_empty(&self) -> bool {
        self.subtasks.is_empty()
    }

    /// The subtasks that must start no later than `i`.
    pub fn predecessors(&self, i: usize) -> Vec<usize> {
        self.precedence
            .iter()
            .filter(|&&(_, j)| j == i)
            .map(|&(p, _)| p)
            .collect()
    }

    /// The subtasks that may not start before `i` starts.
    pub fn successors(&self, i: usize) -> Vec<usize> {
        self.precedence
            .iter()
            .filter(|&&(p, _)| p == i)
            .map(|&(_, j)| j)
            .collect()
    }

    /// Whether `i ≼ j`.
    pub fn precedes(&self, i: usize, j: usize) -> bool {
        self.precedence.contains(&(i, j))
    }

    /// Whether `i ≠ j` (in either order).
    pub fn excludes(&self, i: usize, j: usize) -> bool {
        self.exclusion.contains(&(i.min(j), i.max(j)))
    }

    /// Whether subtask `i` may be assigned next: every predecessor is already assigned.
    pub fn is_ready(&self, i: usize, assigned: &impl Fn(usize) -> bool) -> bool {
        self.predecessors(i).into_iter().all(assigned)
    }

    /// Whether `times[i] = (start, end)` of every subtask respects the poset: `start < end`,
    /// `start_i ≤ start_j` for `i ≼ j`, and no overlap of `[start, end)` for `i ≠ j`.
    pub fn is_respected_by(&self, times: &[(f64, f64)]) -> bool {
        if times.len() != self.subtasks.len()
            || times
                .iter()
                .any(|&(s, e)| s.partial_cmp(&e) != Some(std::cmp::Ordering::Less))
        {
            return false;
        }
        let at = |i: usize| times.get(i).copied().unwrap_or((f64::NAN, f64::NAN));
        let ordered = self.precedence.iter().all(|&(i, j)| at(i).0 <= at(j).0);
        let apart = self.exclusion.iter().all(|&(i, j)| {
            let ((si, ei), (sj, ej)) = (at(i), at(j));
            ei <= sj || ej <= si
        });
        ordered && apart
    }
}

/// One line per subtask, then the relations, e.g. `0 <= 1` and `0 != 1`.
impl fmt::Display for RPoset {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for subtask in &self.subtasks {
            writeln!(
                f,
                "{}: {} (task {})",
                subtask.id,
                subtask.label(),
                subtask.task
            )?;
        }
        for (i, j) in &self.precedence {
            writeln!(f, "{i} <= {j}")?;
        }
        for (i, j) in &self.exclusion {
            writeln!(f, "{i} != {j}")?;
        }
        writeln!(f, "guarantee: {:?}", self.guarantee)
    }
}
