//! Errors of the task language: syntax errors and formulas outside the co-safe fragment.

use thiserror::Error;

/// Why a formula was refused. Every variant names a 1-based source column; `Display` is one line
/// starting with `column N: `.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum LtlError {
    /// The text is not a formula.
    #[error("column {column}: {message}")]
    Syntax {
        /// 1-based column of the offending character or token.
        column: usize,
        /// What was expected and what was found.
        message: String,
    },
    /// The formula parses but is not syntactically co-safe.
    #[error("column {column}: '{operator}' is not co-safe: {reason}")]
    NotCoSafe {
        /// 1-based column of the offending operator in the original source.
        column: usize,
        /// The operator as written canonically (`G`, `R`, `F`, `U`).
        operator: &'static str,
        /// Why the operator is outside the fragment.
        reason: String,
    },
    /// The negation normal form would be too large (nested `<->` double their operands).
    #[error(
        "column {column}: the negation normal form would have about {nodes} nodes (limit {limit}); \
         nested '<->' double their operands"
    )]
    TooLarge {
        /// Column of the formula's start.
        column: usize,
        /// Estimated node count.
        nodes: usize,
        /// The limit.
        limit: usize,
    },
}

impl LtlError {
    /// The 1-based source column the error points at.
    pub fn column(&self) -> usize {
        match self {
            LtlError::Syntax { column, .. }
            | LtlError::NotCoSafe { column, .. }
            | LtlError::TooLarge { column, .. } => *column,
        }
    }

    pub(crate) fn syntax(column: usize, message: impl Into<String>) -> Self {
        LtlError::Syntax {
            column,
            message: message.into(),
        }
    }
}

/// Why an automaton could not be built.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum AutomatonError {
    /// More propositions than a [`Letter`](super::Letter) holds.
    #[error("the formula has {count} propositions; an automaton handles at most {limit}")]
    TooManyPropositions {
        /// Propositions in the formula.
        count: usize,
        /// [`MAX_PROPOSITIONS`](super::MAX_PROPOSITIONS).
        limit: usize,
    },
    /// A state reads too many propositions at once.
    #[error(
        "the residual `{residual}` reads {count} propositions at once; at most {limit} are \
         enumerated per state (split the task into conjuncts)"
    )]
    TooManyLetters {
        /// The residual formula of that state.
        residual: String,
        /// How many propositions it reads.
        count: usize,
        /// [`MAX_CARE_PROPOSITIONS`](super::MAX_CARE_PROPOSITIONS).
        limit: usize,
    },
    /// Too many states.
    #[error("the automaton would have more than {limit} states")]
    TooManyStates {
        /// [`MAX_STATES`](super::MAX_STATES).
        limit: usize,
    },
    /// Too many transitions to compute.
    #[error(
        "the automaton would need more than {limit} transitions (too many propositions read \
         together; split the task into conjuncts)"
    )]
    TooManyTransitions {
        /// [`MAX_TRANSITIONS`](super::MAX_TRANSITIONS).
        limit: usize,
    },
    /// A residual formula grew too large.
    #[error("a residual formula would have more than {limit} disjuncts")]
    ResidualTooLarge {
        /// The clause limit.
        limit: usize,
    },
    /// The negation normal form contained an operator outside the co-safe fragment (cannot
    /// happen for a [`CoSafe`](super::CoSafe)).
    #[error("internal error: `{formula}` is outside the co-safe fragment")]
    NotCoSafe {
        /// The offending subformula.
        formula: String,
    },
}
