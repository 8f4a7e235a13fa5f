//! `umbrella ltl show|check`.

use std::path::PathBuf;

use anyhow::{Context, Result, anyhow, bail};
use clap::Subcommand;
use planner::ltl::{self, StateKind, Word};
use planner::poset::RPoset;
use planner::scene::Scenario;

#[derive(Subcommand)]
pub(crate) enum LtlCmd {
    /// Show the NNF, the automaton and the R-poset of a formula.
    Show {
        /// The sc-LTL formula, e.g. 'F (monitor_a & !film_a & F film_a)'.
        formula: String,
        /// Check propositions against this scene (name or file).
        #[arg(long)]
        scene: Option<String>,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Say whether finite words are good prefixes of a formula (`accept` / `reject`).
    Check {
        /// The sc-LTL formula.
        formula: String,
        /// A word such as '{monitor_a}{}{film_a}'.
        #[arg(long, conflicts_with = "words_file")]
        word: Option<String>,
        /// A file with one word per line (an empty line is the empty word).
        #[arg(long)]
        words_file: Option<PathBuf>,
        /// Check propositions against this scene (name or file).
        #[arg(long)]
        scene: Option<String>,
    },
}

fn parse(formula: &str, scene: &Option<String>) -> Result<ltl::CoSafe> {
    match scene {
        Some(name) => {
            let s = Scenario::load(name)?;
            planner::scene::check_task_formula(&s, formula).map_err(|e| anyhow!("formula {e}"))
        }
        None => ltl::parse_co_safe(formula).map_err(|e| anyhow!("formula {e}")),
    }
}

pub(crate) fn run(cmd: LtlCmd) -> Result<()> {
    match cmd {
        LtlCmd::Show {
            formula,
            scene,
            json,
        } => show(&formula, &scene, json),
        LtlCmd::Check {
            formula,
            word,
            words_file,
            scene,
        } => {
            let f = parse(&formula, &scene)?;
            let dfa = f.automaton().map_err(|e| anyhow!("{e}"))?;
            let words: Vec<String> = match (word, words_file) {
                (Some(w), None) => vec![w],
                (None, Some(path)) => std::fs::read_to_string(&path)
                    .with_context(|| format!("cannot read {}", path.display()))?
                    .lines()
                    .map(str::to_string)
                    .collect(),
                _ => bail!("give --word W or --words-file FILE"),
            };
            // Parse every word first, so a bad line gives an error before any output.
            let parsed: Vec<Word> = words
                .iter()
                .enumerate()
                .map(|(i, w)| Word::parse(w).map_err(|e| anyhow!("word on line {}: {e}", i + 1)))
                .collect::<Result<_>>()?;
            for w in &parsed {
                println!(
                    "{}",
                    if dfa.accepts_word(w) {
                        "accept"
                    } else {
                        "reject"
                    }
                );
            }
            Ok(())
        }
    }
}

fn show(formula: &str, scene: &Option<String>, json: bool) -> Result<()> {
    let f = parse(formula, scene)?;
    let dfa = f.automaton().map_err(|e| anyhow!("{e}"))?;
    let poset = RPoset::for_formula(&f, 0).map_err(|e| anyhow!("{e}"))?;
    let kind = |k: StateKind| match k {
        StateKind::Accepting => "accepting",
        StateKind::Rejecting => "rejecting",
        StateKind::Open => "open",
    };
    if json {
        let value = serde_json::json!({
            "formula": f.formula().to_string(),
            "nnf": f.nnf().to_string(),
            "propositions": f.propositions(),
            "automaton": {
                "initial": dfa.initial(),
                "states": dfa.states().iter().enumerate().map(|(i, s)| serde_json::json!({
                    "id": i, "residual": s.residual().to_string(), "kind": kind(s.kind()),
                })).collect::<Vec<_>>(),
                "edges": dfa.edges().iter().map(|e| serde_json::json!({
                    "from": e.from, "to": e.to, "guard": e.guard.to_string(),
                })).collect::<Vec<_>>(),
            },
            "poset": {
                "subtasks": poset.subtasks.iter().map(|s| s.label()).collect::<Vec<_>>(),
                "precedence": poset.precedence,
                "exclusion": poset.exclusion,
            },
        });
        println!("{}", serde_json::to_string_pretty(&value)?);
        return Ok(());
    }
    println!("formula: {}", f.formula());
    println!("NNF:     {}", f.nnf());
    println!(
        "automaton: {} states, initial {}",
        dfa.states().len(),
        dfa.initial()
    );
    for (i, s) in dfa.states().iter().enumerate() {
        println!("  state {i} [{}] {}", kind(s.kind()), s.residual());
    }
    for e in dfa.edges() {
        println!("  {} -> {} on {}", e.from, e.to, e.guard);
    }
    println!("R-poset: {} subtasks", poset.subtasks.len());
    for s in &poset.subtasks {
        println!("  subtask {} {}", s.id, s.label());
    }
    for (a, b) in &poset.precedence {
        println!(
            "  precedence {} ≼ {}",
            poset.subtasks[*a].label(),
            poset.subtasks[*b].label()
        );
    }
    for (a, b) in &poset.exclusion {
        println!(
            "  exclusion {} ≠ {}",
            poset.subtasks[*a].label(),
            poset.subtasks[*b].label()
        );
    }
    Ok(())
}
