//! The word induced by a timed execution of subtasks, and checking it against tasks.

use crate::ltl::{CoSafe, Dfa, PropSet, Word};

use super::PosetError;

/// One executed subtask: its propositions hold during `[start, end)`.
#[derive(Debug, Clone, PartialEq)]
pub struct TraceEntry {
    /// Propositions made true while it runs.
    pub props: Vec<String>,
    /// Start time.
    pub start: f64,
    /// End time (must exceed `start`).
    pub end: f64,
}

impl TraceEntry {
    /// An entry from any list of names.
    pub fn new(props: impl IntoIterator<Item = impl Into<String>>, start: f64, end: f64) -> Self {
        TraceEntry {
            props: props.into_iter().map(Into::into).collect(),
            start,
            end,
        }
    }
}

/// The induced word of a trace.
///
/// All start and end instants are collected and sorted (equal instants merge). Between each
/// pair of consecutive instants `t_k < t_{k+1}` there is one letter: the propositions of the
/// entries running then, i.e. with `start ≤ t_k < end`. So the word begins at the earliest start
/// and ends at the last end; a stretch where nothing runs gives an empty letter `{}`.
/// Consecutive equal letters are kept, not collapsed: collapsing would change verdicts for
/// formulas with `X`, and keeping them is what an observer sampling at every instant sees.
/// The empty trace gives the empty word.
pub fn trace_word(trace: &[TraceEntry]) -> Result<Word, PosetError> {
    trace_word_from(trace, f64::NEG_INFINITY)
}

/// The induced word of the part of a trace from time `from` on: as [`trace_word`], with only
/// the instants at or after `from`, and `from` itself when an entry runs across it (so the
/// first letter holds what is already running). This is the word a task released at `from`
/// is judged on.
pub fn trace_word_from(trace: &[TraceEntry], from: f64) -> Result<Word, PosetError> {
    for (index, entry) in trace.iter().enumerate() {
        let valid = entry.start.is_finite() && entry.end.is_finite() && entry.end > entry.start;
        if !valid {
            return Err(PosetError::InvalidInterval {
                index,
                start: entry.start,
                end: entry.end,
            });
        }
    }
    let mut instants: Vec<f64> = trace
        .iter()
        .flat_map(|e| [e.start, e.end])
        .filter(|&t| t >= from)
        .collect();
    if trace.iter().any(|e| e.start < from && from < e.end) {
        instants.push(from);
    }
    instants.sort_by(f64::total_cmp);
    instants.dedup();
    let letters = instants
        .windows(2)
        .map(|pair| {
            let t = pair[0];
            trace
                .iter()
                .filter(|e| e.start <= t && t < e.end)
                .flat_map(|e| e.props.iter().cloned())
                .collect::<PropSet>()
        })
        .collect();
    Ok(Word::new(letters))
}

/// Whether the trace's induced word is a good prefix of every formula (task `i` of the error
/// is the index into `formulas`).
pub fn check_trace(formulas: &[CoSafe], trace: &[TraceEntry]) -> Result<bool, PosetError> {
    let automata = formulas
        .iter()
        .enumerate()
        .map(|(task, formula)| {
            formula.automaton().map_err(|source| PosetError::Automaton {
                task,
                formula: formula.to_string(),
                source,
            })
        })
        .collect::<Result<Vec<_>, _>>()?;
    check_trace_with(&automata, trace)
}

/// As [`check_trace`], with the automata already built.
pub fn check_trace_with(automata: &[Dfa], trace: &[TraceEntry]) -> Result<bool, PosetError> {
    let word = trace_word(trace)?;
    Ok(automata.iter().all(|dfa| dfa.accepts_word(&word)))
}

/// Whether each task's word, from its release time on ([`trace_word_from`]), is a good prefix
/// of its formula: the check for a mission whose tasks arrive online. `tasks` pairs each
/// formula with its release time; task `i` of an error is the index into `tasks`.
pub fn check_released(tasks: &[(CoSafe, f64)], trace: &[TraceEntry]) -> Result<bool, PosetError> {
    for (task, (formula, release)) in tasks.iter().enumerate() {
        let dfa = formula
            .automaton()
            .map_err(|source| PosetError::Automaton {
                task,
                formula: formula.to_string(),
                source,
            })?;
        if !dfa.accepts_word(&trace_word_from(trace, *release)?) {
            return Ok(false);
        }
    }
    Ok(true)
}
