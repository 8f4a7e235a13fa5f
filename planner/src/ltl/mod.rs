//! Linear temporal logic for team tasks: parsing, negation normal form, co-safety and the
//! finite automaton of good prefixes.
//!
//! The pipeline is [`parse`] → [`CoSafe::new`] (negation normal form and the syntactic
//! co-safety check) → [`CoSafe::automaton`], a [`Dfa`] whose letters are sets of propositions
//! and which accepts a finite word exactly when every infinite continuation of it satisfies the
//! formula. [`parse_co_safe`] does the first two steps.
//!
//! # Syntax
//!
//! | written                | meaning                                   |
//! |------------------------|-------------------------------------------|
//! | `true`, `false`        | constants                                 |
//! | `patrol_s1`            | a proposition, `[a-z_][a-z0-9_]*`         |
//! | `!φ`                   | not                                       |
//! | `X φ`                  | next                                      |
//! | `F φ`, `<> φ`          | eventually                                |
//! | `G φ`, `[] φ`          | always                                    |
//! | `φ U ψ`, `φ R ψ`       | until, release (right-associative)        |
//! | `φ & ψ`, `φ && ψ`      | and                                       |
//! | `φ \| ψ`, `φ \|\| ψ`   | or                                        |
//! | `φ -> ψ`               | implies (right-associative)               |
//! | `φ <-> ψ`              | if and only if                            |
//!
//! Prefix operators bind tightest, then `U`/`R`, `&`, `|`, `->`, `<->`. Uppercase `F G X U R`
//! are always operators, so `Fa` reads as `F a`. Errors name a 1-based column:
//! `column 5: expected a formula after '&', found end of input`.
//!
//! ```
//! use planner::ltl::{parse_co_safe, Word};
//! let task = parse_co_safe("F (monitor_a & !film_a & F film_a)").unwrap();
//! let dfa = task.automaton().unwrap();
//! assert!(dfa.accepts_word(&"{monitor_a}{}{film_a}".parse::<Word>().unwrap()));
//! assert!(!dfa.accepts_word(&"{monitor_a,film_a}".parse::<Word>().unwrap()));
//! ```

mod ast;
mod cosafe;
mod dfa;
mod error;
mod guard;
mod letter;
mod lexer;
mod parser;
mod residual;

pub use ast::{BinaryOp, Formula, FormulaKind, Span, UnaryOp};
pub use cosafe::{CoSafe, MAX_NNF_NODES};
pub use dfa::{
    AutomatonError, Dfa, DfaState, Edge, MAX_CARE_PROPOSITIONS, MAX_PROPOSITIONS, MAX_STATES,
    MAX_TRANSITIONS, StateKind,
};
pub use error::LtlError;
pub use guard::{Guard, Literal};
pub use letter::{Letter, PropSet, Word, WordError};

/// The deepest formula tree (and parenthesis nesting) [`parse`] accepts.
pub const MAX_DEPTH: usize = parser::MAX_DEPTH;

/// Parses an LTL formula in infix syntax (see the [module docs](self)).
pub fn parse(src: &str) -> Result<Formula, LtlError> {
    parser::parse(src)
}

/// Parses a formula and checks that it is syntactically co-safe.
pub fn parse_co_safe(src: &str) -> Result<CoSafe, LtlError> {
    CoSafe::new(parse(src)?)
}
