//! The syntactically co-safe fragment: after negation normal form only `true`, `false`,
//! literals, `&`, `|`, `X`, `U` and `F`.

use std::collections::BTreeSet;
use std::fmt;
use std::str::FromStr;

use super::ast::{BinaryOp, Formula, FormulaKind, UnaryOp};
use super::error::LtlError;

/// The largest negation normal form accepted, in nodes.
pub const MAX_NNF_NODES: usize = 100_000;

/// A formula checked to be syntactically co-safe, with its negation normal form.
///
/// Co-safe formulas are exactly those whose satisfaction is witnessed by a finite prefix (a
/// *good prefix*: every infinite continuation satisfies the formula), which is what a team task
/// needs: the task is done once such a prefix has been executed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CoSafe {
    formula: Formula,
    nnf: Formula,
    propositions: Vec<String>,
}

impl CoSafe {
    /// Checks `formula` and computes its negation normal form.
    ///
    /// A `G` or `R`, or an `F` or `U` that negation turns into one (under `!`, on the left of
    /// `->`, or under `<->`), is an [`LtlError::NotCoSafe`] pointing at that operator.
    pub fn new(formula: Formula) -> Result<Self, LtlError> {
        check_polarity(&formula, true, None)?;
        let nodes = nnf_size(&formula);
        if nodes > MAX_NNF_NODES {
            return Err(LtlError::TooLarge {
                column: formula.span.column.max(1),
                nodes,
                limit: MAX_NNF_NODES,
            });
        }
        let nnf = formula.to_nnf();
        let propositions = formula.propositions();
        Ok(CoSafe {
            formula,
            nnf,
            propositions,
        })
    }

    /// The formula as parsed.
    pub fn formula(&self) -> &Formula {
        &self.formula
    }

    /// Its negation normal form (uses only `true`, `false`, literals, `&`, `|`, `X`, `U`, `F`).
    pub fn nnf(&self) -> &Formula {
        &self.nnf
    }

    /// The propositions of the formula, sorted; bit `i` of a [`Letter`](super::Letter) for this
    /// formula's automaton stands for `propositions()[i]`.
    pub fn propositions(&self) -> &[String] {
        &self.propositions
    }

    /// Propositions that occur negated (`!p`) in the negation normal form. Making such a
    /// proposition true can falsify the formula; making any other one true never can.
    pub fn negated_propositions(&self) -> Vec<String> {
        let mut found = BTreeSet::new();
        collect_negated(&self.nnf, &mut found);
        found.into_iter().collect()
    }
}

impl fmt::Display for CoSafe {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        self.formula.fmt(f)
    }
}

impl FromStr for CoSafe {
    type Err = LtlError;

    fn from_str(src: &str) -> Result<Self, LtlError> {
        super::parse_co_safe(src)
    }
}

fn collect_negated(f: &Formula, found: &mut BTreeSet<String>) {
    match &f.kind {
        FormulaKind::Unary(UnaryOp::Not, operand) => {
            if let FormulaKind::Prop(name) = &operand.kind {
                found.insert(name.clone());
            }
        }
        FormulaKind::Unary(_, operand) => collect_negated(operand, found),
        FormulaKind::Binary(_, lhs, rhs) => {
            collect_negated(lhs, found);
            collect_negated(rhs, found);
        }
        FormulaKind::True | FormulaKind::False | FormulaKind::Prop(_) => {}
    }
}

/// What made an occurrence negative, for the error message.
#[derive(Debug, Clone, Copy)]
enum Negation {
    Not(usize),
    ImpliesLeft(usize),
    Iff(usize),
}

impl Negation {
    fn describe(self) -> String {
        match self {
            Negation::Not(column) => format!("it is negated by the '!' at column {column}"),
            Negation::ImpliesLeft(column) => {
                format!("it is on the left of the '->' at column {column}, which negates it")
            }
            Negation::Iff(column) => format!(
                "it is an operand of the '<->' at column {column}, which also uses it negated"
            ),
        }
    }
}

/// Walks the original formula tracking in which polarities each node is used (`positive`, and
/// `negative` with its cause), visiting every node once.
fn check_polarity(f: &Formula, positive: bool, negative: Option<Negation>) -> Result<(), LtlError> {
    let column = f.op_span.column;
    match &f.kind {
        FormulaKind::True | FormulaKind::False | FormulaKind::Prop(_) => Ok(()),
        FormulaKind::Unary(op, operand) => {
            match op {
                UnaryOp::Not => {
                    let flipped = positive.then_some(Negation::Not(column));
                    return check_polarity(operand, negative.is_some(), flipped);
                }
                UnaryOp::Next => {}
                UnaryOp::Eventually => refuse_negated(f, "F", "'G' (always)", negative)?,
                UnaryOp::Always => refuse_positive(f, "G", positive)?,
            }
            check_polarity(operand, positive, negative)
        }
        FormulaKind::Binary(op, lhs, rhs) => {
            let (lhs_positive, lhs_negative, rhs_negative) = match op {
                BinaryOp::And | BinaryOp::Or => (positive, negative, negative),
                BinaryOp::Until => {
                    refuse_negated(f, "U", "'R' (release)", negative)?;
                    (positive, negative, negative)
                }
                BinaryOp::Release => {
                    refuse_positive(f, "R", positive)?;
                    (positive, negative, negative)
                }
                BinaryOp::Implies => (
                    negative.is_some(),
                    positive.then_some(Negation::ImpliesLeft(column)),
                    negative,
                ),
                BinaryOp::Iff => {
                    let used = positive || negative.is_some();
                    let both = used.then_some(Negation::Iff(column));
                    check_polarity(lhs, used, both)?;
                    return check_polarity(rhs, used, both);
                }
            };
            check_polarity(lhs, lhs_positive, lhs_negative)?;
            check_polarity(rhs, positive, rhs_negative)
        }
    }
}

fn refuse_positive(f: &Formula, operator: &'static str, positive: bool) -> Result<(), LtlError> {
    if !positive {
        return Ok(());
    }
    let reason = match operator {
        "G" => "'always' constrains the whole infinite run, so no finite prefix can witness it",
        _ => {
            "'release' may require its right operand to hold forever, so no finite prefix can witness it"
        }
    };
    Err(LtlError::NotCoSafe {
        column: f.op_span.column,
        operator,
        reason: reason.to_owned(),
    })
}

fn refuse_negated(
    f: &Formula,
    operator: &'static str,
    dual: &str,
    negative: Option<Negation>,
) -> Result<(), LtlError> {
    let Some(cause) = negative else {
        return Ok(());
    };
    Err(LtlError::NotCoSafe {
        column: f.op_span.column,
        operator,
        reason: format!(
            "{}, so it becomes {dual}, which no finite prefix can witness",
            cause.describe()
        ),
    })
}

/// Node count of the negation normal form, computed without building it (saturating).
fn nnf_size(f: &Formula) -> usize {
    match &f.kind {
        FormulaKind::True | FormulaKind::False => 1,
        FormulaKind::Prop(_) => 2,
        FormulaKind::Unary(_, operand) => nnf_size(operand).saturating_add(1),
        FormulaKind::Binary(op, lhs, rhs) => {
            let operands = nnf_size(lhs).saturating_add(nnf_size(rhs));
            match op {
                BinaryOp::Iff => operands.saturating_mul(2).saturating_add(3),
                _ => operands.saturating_add(1),
            }
        }
    }
}
