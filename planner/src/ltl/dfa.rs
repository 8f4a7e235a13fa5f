//! The deterministic automaton of good prefixes of a co-safe formula, built by formula
//! progression.
//!
//! States are residual formulas (see [`residual`](super::residual)); from each state every
//! letter over the propositions that state reads is progressed. A residual is *valid* when
//! every infinite continuation satisfies it (e.g. `a | !a`, reached by `X (a | !a)` after one
//! letter, is valid without being syntactically `true`). For co-safe formulas an infinite word
//! satisfies a residual iff its progression reaches `true`, so a state is valid iff every
//! infinite path from it reaches `true`: the least fixed point of "`true`, or all successors
//! valid". All valid states are merged into one accepting sink and all states that cannot reach
//! it into one rejecting sink. A finite word is accepted exactly when it is a good prefix.

use std::collections::{HashMap, VecDeque};
use std::fmt;

use super::ast::Formula;
use super::cosafe::CoSafe;
pub use super::error::AutomatonError;
use super::guard::Guard;
use super::letter::{Letter, PropSet, Word};
use super::residual::{Arena, Dnf};

/// Most propositions per formula (the width of a [`Letter`]).
pub const MAX_PROPOSITIONS: usize = 64;
/// Most propositions one state may read at once (it enumerates `2^n` letters).
pub const MAX_CARE_PROPOSITIONS: usize = 16;
/// Most states of one automaton.
pub const MAX_STATES: usize = 4096;
/// Most (state, letter) progressions computed while building one automaton.
pub const MAX_TRANSITIONS: usize = 1 << 20;

/// What a state means for acceptance.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum StateKind {
    /// The accepting sink: the word read so far is a good prefix.
    Accepting,
    /// The rejecting sink: no continuation can reach acceptance.
    Rejecting,
    /// Neither yet.
    Open,
}

/// One automaton state.
#[derive(Debug, Clone)]
pub struct DfaState {
    residual: Formula,
    kind: StateKind,
    care: Vec<usize>,
    targets: Vec<usize>,
}

impl DfaState {
    /// The residual formula still to be satisfied (`true` / `false` for the sinks).
    pub fn residual(&self) -> &Formula {
        &self.residual
    }

    /// Accepting sink, rejecting sink or open.
    pub fn kind(&self) -> StateKind {
        self.kind
    }

    /// Indices of the propositions this state reads; the others do not affect its transitions.
    pub fn care(&self) -> &[usize] {
        &self.care
    }

    fn packed(&self, letter: Letter) -> usize {
        self.care
            .iter()
            .enumerate()
            .filter(|&(_, &prop)| letter.contains(prop))
            .fold(0, |acc, (j, _)| acc | 1 << j)
    }

    fn unpacked(&self, packed: usize) -> Letter {
        Letter::from_indices(
            self.care
                .iter()
                .enumerate()
                .filter(|&(j, _)| packed & (1 << j) != 0)
                .map(|(_, &prop)| prop),
        )
    }
}

/// A transition with a readable label.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Edge {
    /// Source state.
    pub from: usize,
    /// Target state.
    pub to: usize,
    /// The letters taking it.
    pub guard: Guard,
}

/// The deterministic automaton of good prefixes of a [`CoSafe`] formula.
#[derive(Debug, Clone)]
pub struct Dfa {
    propositions: Vec<String>,
    states: Vec<DfaState>,
    initial: usize,
}

/// The progression graph before sinks are merged.
struct Graph {
    arena: Arena,
    residuals: Vec<Dnf>,
    index: HashMap<Dnf, usize>,
    care: Vec<Vec<usize>>,
    targets: Vec<Vec<usize>>,
    transitions: usize,
}

impl Graph {
    fn state_of(&mut self, dnf: Dnf) -> Result<usize, AutomatonError> {
        if let Some(&id) = self.index.get(&dnf) {
            return Ok(id);
        }
        if self.residuals.len() >= MAX_STATES {
            return Err(AutomatonError::TooManyStates { limit: MAX_STATES });
        }
        let id = self.residuals.len();
        self.index.insert(dnf.clone(), id);
        self.residuals.push(dnf);
        Ok(id)
    }

    /// Progresses state `id` by every letter over the propositions it reads.
    fn expand(&mut self, id: usize, props: &[String]) -> Result<(), AutomatonError> {
        let dnf = self.residuals[id].clone();
        let mask = self.arena.now_mask(&dnf);
        let care: Vec<usize> = (0..MAX_PROPOSITIONS)
            .filter(|&p| mask & (1 << p) != 0)
            .collect();
        if care.len() > MAX_CARE_PROPOSITIONS {
            return Err(AutomatonError::TooManyLetters {
                residual: self.arena.dnf_formula(&dnf, props).to_string(),
                count: care.len(),
                limit: MAX_CARE_PROPOSITIONS,
            });
        }
        self.transitions += 1 << care.len();
        if self.transitions > MAX_TRANSITIONS {
            return Err(AutomatonError::TooManyTransitions {
                limit: MAX_TRANSITIONS,
            });
        }
        let mut targets = Vec::with_capacity(1 << care.len());
        for packed in 0..1usize << care.len() {
            let letter = Letter::from_indices(
                care.iter()
                    .enumerate()
                    .filter(|&(j, _)| packed & (1 << j) != 0)
                    .map(|(_, &p)| p),
            );
            let next = self.arena.progress(&dnf, letter)?;
            targets.push(self.state_of(next)?);
        }
        self.care.push(care);
        self.targets.push(targets);
        Ok(())
    }

    /// Least fixed point: `true`, or every successor valid.
    fn valid_states(&self) -> Vec<bool> {
        let mut valid: Vec<bool> = self.residuals.iter().map(Dnf::is_true).collect();
        let mut changed = true;
        while changed {
            changed = false;
            for (id, targets) in self.targets.iter().enumerate() {
                if !valid[id] && targets.iter().all(|&t| valid[t]) {
                    valid[id] = true;
                    changed = true;
                }
            }
        }
        valid
    }

    /// States from which some valid state is reachable.
    fn live_states(&self, valid: &[bool]) -> Vec<bool> {
        let mut predecessors = vec![Vec::new(); self.residuals.len()];
        for (id, targets) in self.targets.iter().enumerate() {
            for &t in targets {
                predecessors[t].push(id);
            }
        }
        let mut live = valid.to_vec();
        let mut queue: VecDeque<usize> = (0..live.len()).filter(|&s| live[s]).collect();
        while let Some(s) = queue.pop_front() {
            for &p in &predecessors[s] {
                if !live[p] {
                    live[p] = true;
                    queue.push_back(p);
                }
            }
        }
        live
    }
}

impl Dfa {
    /// Builds the automaton of `formula`.
    pub fn new(formula: &CoSafe) -> Result<Self, AutomatonError> {
        let props = formula.propositions().to_vec();
        if props.len() > MAX_PROPOSITIONS {
            return Err(AutomatonError::TooManyPropositions {
                count: props.len(),
                limit: MAX_PROPOSITIONS,
            });
        }
        let mut graph = Graph {
            arena: Arena::default(),
            residuals: Vec::new(),
            index: HashMap::new(),
            care: Vec::new(),
            targets: Vec::new(),
            transitions: 0,
        };
        let root = graph.arena.intern(formula.nnf(), &props)?;
        let root = graph.arena.dnf_of(root)?;
        graph.state_of(root)?;
        let mut next = 0;
        while next < graph.residuals.len() {
            graph.expand(next, &props)?;
            next += 1;
        }
        Ok(Dfa::quotient(&graph, props))
    }

    /// Merges valid states into the accepting sink and dead ones into the rejecting sink, keeping
    /// the states reachable from the initial one (numbered breadth-first, initial = 0).
    fn quotient(graph: &Graph, propositions: Vec<String>) -> Dfa {
        let valid = graph.valid_states();
        let live = graph.live_states(&valid);
        let mut quotient = Quotient {
            graph,
            valid,
            live,
            propositions: &propositions,
            states: Vec::new(),
            ids: HashMap::new(),
            queue: VecDeque::new(),
        };
        let initial = quotient.id_of(0);
        while let Some(s) = quotient.queue.pop_front() {
            let targets = graph.targets[s]
                .iter()
                .map(|&t| quotient.id_of(t))
                .collect();
            let id = quotient.id_of(s);
            quotient.states[id].targets = targets;
        }
        let states = quotient.states;
        Dfa {
            propositions,
            states,
            initial,
        }
    }
}

/// A state of the merged automaton, by where it came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
enum Class {
    Accepting,
    Rejecting,
    Open(usize),
}

/// Numbers the merged states as they are discovered.
struct Quotient<'g> {
    graph: &'g Graph,
    valid: Vec<bool>,
    live: Vec<bool>,
    propositions: &'g [String],
    states: Vec<DfaState>,
    ids: HashMap<Class, usize>,
    queue: VecDeque<usize>,
}

impl Quotient<'_> {
    fn class(&self, s: usize) -> Class {
        match (self.valid[s], self.live[s]) {
            (true, _) => Class::Accepting,
            (false, false) => Class::Rejecting,
            (false, true) => Class::Open(s),
        }
    }

    /// The merged id of progression state `s`, creating it on first sight.
    fn id_of(&mut self, s: usize) -> usize {
        let class = self.class(s);
        if let Some(&id) = self.ids.get(&class) {
            return id;
        }
        let id = self.states.len();
        self.ids.insert(class, id);
        let state = match class {
            Class::Open(s) => {
                self.queue.push_back(s);
                DfaState {
                    residual: self
                        .graph
                        .arena
                        .dnf_formula(&self.graph.residuals[s], self.propositions),
                    kind: StateKind::Open,
                    care: self.graph.care[s].clone(),
                    targets: Vec::new(),
                }
            }
            sink => DfaState {
                residual: Formula::constant(sink == Class::Accepting),
                kind: if sink == Class::Accepting {
                    StateKind::Accepting
                } else {
                    StateKind::Rejecting
                },
                care: Vec::new(),
                targets: vec![id],
            },
        };
        self.states.push(state);
        id
    }
}

impl Dfa {
    /// The formula's propositions; bit `i` of a [`Letter`] stands for `propositions()[i]`.
    pub fn propositions(&self) -> &[String] {
        &self.propositions
    }

    /// All states; indices are state ids.
    pub fn states(&self) -> &[DfaState] {
        &self.states
    }

    /// The initial state (always 0).
    pub fn initial(&self) -> usize {
        self.initial
    }

    /// Whether `state` is the accepting sink.
    pub fn is_accepting(&self, state: usize) -> bool {
        self.kind(state) == Some(StateKind::Accepting)
    }

    /// Whether `state` is the rejecting sink.
    pub fn is_rejecting(&self, state: usize) -> bool {
        self.kind(state) == Some(StateKind::Rejecting)
    }

    fn kind(&self, state: usize) -> Option<StateKind> {
        self.states.get(state).map(DfaState::kind)
    }

    /// The accepting sink, if reachable (it is not for unsatisfiable formulas).
    pub fn accepting_state(&self) -> Option<usize> {
        self.states
            .iter()
            .position(|s| s.kind == StateKind::Accepting)
    }

    /// The successor of `state` on `letter` (an unknown `state` is returned unchanged).
    pub fn step(&self, state: usize, letter: Letter) -> usize {
        match self.states.get(state) {
            Some(s) => s.targets.get(s.packed(letter)).copied().unwrap_or(state),
            None => state,
        }
    }

    /// The state reached from the initial one by reading `word`.
    pub fn run(&self, word: &[Letter]) -> usize {
        word.iter()
            .fold(self.initial, |s, &letter| self.step(s, letter))
    }

    /// Whether `word` is a good prefix of the formula.
    pub fn accepts(&self, word: &[Letter]) -> bool {
        self.is_accepting(self.run(word))
    }

    /// This automaton's letter for a set of names (names it does not know are ignored).
    pub fn letter(&self, names: &PropSet) -> Letter {
        Letter::from_indices(
            names
                .iter()
                .filter_map(|name| self.propositions.binary_search(name).ok()),
        )
    }

    /// Whether a word given by names is a good prefix.
    pub fn accepts_word(&self, word: &Word) -> bool {
        let letters: Vec<Letter> = word.letters().iter().map(|l| self.letter(l)).collect();
        self.accepts(&letters)
    }

    /// The letters over `from`'s [`care`](DfaState::care) propositions that lead to `to`
    /// (propositions outside the care set are absent from the returned letters).
    pub fn letters_between(&self, from: usize, to: usize) -> Vec<Letter> {
        let Some(state) = self.states.get(from) else {
            return Vec::new();
        };
        (0..state.targets.len())
            .filter(|&packed| state.targets[packed] == to)
            .map(|packed| state.unpacked(packed))
            .collect()
    }

    /// The distinct successors of `state`, ascending.
    pub fn successors(&self, state: usize) -> Vec<usize> {
        let mut targets = self
            .states
            .get(state)
            .map(|s| s.targets.clone())
            .unwrap_or_default();
        targets.sort_unstable();
        targets.dedup();
        targets
    }

    /// Every transition, one per (source, target) pair, with its guard.
    pub fn edges(&self) -> Vec<Edge> {
        let mut edges = Vec::new();
        for (from, state) in self.states.iter().enumerate() {
            let names: Vec<&str> = state
                .care
                .iter()
                .map(|&p| self.propositions[p].as_str())
                .collect();
            let mut targets = state.targets.clone();
            targets.sort_unstable();
            targets.dedup();
            for to in targets {
                let on: Vec<bool> = state.targets.iter().map(|&t| t == to).collect();
                let guard = Guard::from_on_set(&names, &on);
                edges.push(Edge { from, to, guard });
            }
        }
        edges
    }
}

/// One line per state (`*` accepting, `x` rejecting, `>` initial) and per edge.
impl fmt::Display for Dfa {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (id, state) in self.states.iter().enumerate() {
            let mark = match state.kind {
                StateKind::Accepting => "*",
                StateKind::Rejecting => "x",
                StateKind::Open => " ",
            };
            let initial = if id == self.initial { ">" } else { " " };
            writeln!(f, "{initial}{mark} s{id}: {}", state.residual)?;
        }
        for edge in self.edges() {
            writeln!(f, "  s{} -> s{} [{}]", edge.from, edge.to, edge.guard)?;
        }
        Ok(())
    }
}
/// The automaton of a formula, built here so that the fragment ([`CoSafe`]) knows nothing of
/// automata.
impl CoSafe {
    /// The deterministic automaton of good prefixes (see [`Dfa`]).
    pub fn automaton(&self) -> Result<Dfa, AutomatonError> {
        Dfa::new(self)
    }
}
