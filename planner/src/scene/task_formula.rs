//! A scene's task formulas checked against its propositions (`<collaboration>_<target>`).

use super::Scenario;
use crate::ltl::{CoSafe, Formula};

/// A problem with a task formula, with its 1-based column in the formula text.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("column {column}: {message}")]
pub struct FormulaError {
    /// 1-based column in the formula text.
    pub column: usize,
    /// What is wrong.
    pub message: String,
}

/// Checks that every proposition of `formula` names a collaboration and a target of the scene.
pub fn check_propositions(scenario: &Scenario, formula: &Formula) -> Result<(), FormulaError> {
    for (prop, span) in formula.proposition_occurrences() {
        if scenario.resolve_proposition(prop).is_none() {
            let collabs: Vec<&str> = scenario
                .collaborations
                .iter()
                .map(|c| c.name.as_str())
                .collect();
            let targets: Vec<&str> = scenario.targets.iter().map(|t| t.name.as_str()).collect();
            return Err(FormulaError {
                column: span.column,
                message: format!(
                    "proposition `{prop}` names no collaboration and target of scene `{}` \
                     (expected <collaboration>_<target>; collaborations: {}; targets: {})",
                    scenario.name,
                    collabs.join(", "),
                    targets.join(", ")
                ),
            });
        }
    }
    Ok(())
}

/// Full check of a task formula for a scene: syntax, co-safety and propositions. Returns the
/// parsed formula.
pub fn check_task_formula(scenario: &Scenario, formula: &str) -> Result<CoSafe, FormulaError> {
    let parsed = crate::ltl::parse_co_safe(formula).map_err(|e| FormulaError {
        column: e.column(),
        message: strip_column_prefix(&e.to_string()),
    })?;
    check_propositions(scenario, parsed.formula())?;
    Ok(parsed)
}

/// `column N: message` → `message` (the column is carried separately).
fn strip_column_prefix(text: &str) -> String {
    match text.split_once(": ") {
        Some((head, rest)) if head.starts_with("column ") => rest.to_string(),
        _ => text.to_string(),
    }
}
