//! Residual formulas and formula progression.
//!
//! The negation normal form is hash-consed into an [`Arena`] of [`Node`]s (so equal subformulas
//! share one id, and `And`/`Or` operands are ordered). A residual is kept as a canonical [`Dnf`]
//! over *atoms* — literals and the temporal nodes `X`, `U`, `F` of the original formula: clauses
//! are sorted and deduplicated, contradictory clauses (`p & !p`) are dropped and a clause that
//! contains another is absorbed. Progression only ever produces Boolean combinations of the
//! original formula's subformulas, so there are finitely many such residuals.

use std::collections::HashMap;

use super::ast::{BinaryOp, Formula, FormulaKind, UnaryOp};
use super::error::AutomatonError;
use super::letter::Letter;

/// Index of a node in the arena.
pub(crate) type NodeId = u32;

/// The most clauses a residual may have.
pub(crate) const MAX_CLAUSES: usize = 4096;

/// One hash-consed node of a negation-normal-form formula over proposition indices.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub(crate) enum Node {
    True,
    False,
    Lit { prop: u8, positive: bool },
    And(NodeId, NodeId),
    Or(NodeId, NodeId),
    Next(NodeId),
    Until(NodeId, NodeId),
    Eventually(NodeId),
}

/// A residual in canonical disjunctive normal form over atom ids. `[]` is false, `[[]]` true.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub(crate) struct Dnf(Vec<Vec<NodeId>>);

impl Dnf {
    pub(crate) fn truth() -> Self {
        Dnf(vec![Vec::new()])
    }

    pub(crate) fn falsity() -> Self {
        Dnf(Vec::new())
    }

    fn atom(id: NodeId) -> Self {
        Dnf(vec![vec![id]])
    }

    pub(crate) fn is_true(&self) -> bool {
        self.0.first().is_some_and(Vec::is_empty)
    }

    pub(crate) fn is_false(&self) -> bool {
        self.0.is_empty()
    }
}

/// Whether every element of sorted `small` is in sorted `big`.
fn is_subset(small: &[NodeId], big: &[NodeId]) -> bool {
    let mut rest = big.iter();
    small.iter().all(|x| rest.any(|y| y == x))
}

/// The hash-consed nodes of one formula, with cached normal forms.
#[derive(Debug, Default)]
pub(crate) struct Arena {
    nodes: Vec<Node>,
    index: HashMap<Node, NodeId>,
    /// Per node: the propositions its progression reads in the current step.
    now: Vec<u64>,
    dnf: HashMap<NodeId, Dnf>,
}

impl Arena {
    fn mk(&mut self, node: Node) -> NodeId {
        if let Some(&id) = self.index.get(&node) {
            return id;
        }
        let id = self.nodes.len() as NodeId;
        let now = match node {
            Node::True | Node::False | Node::Next(_) => 0,
            Node::Lit { prop, .. } => 1 << prop,
            Node::And(a, b) | Node::Or(a, b) | Node::Until(a, b) => self.now_of(a) | self.now_of(b),
            Node::Eventually(a) => self.now_of(a),
        };
        self.nodes.push(node);
        self.now.push(now);
        self.index.insert(node, id);
        id
    }

    fn node(&self, id: NodeId) -> Node {
        self.nodes.get(id as usize).copied().unwrap_or(Node::False)
    }

    fn now_of(&self, id: NodeId) -> u64 {
        self.now.get(id as usize).copied().unwrap_or(0)
    }

    fn constant(&mut self, value: bool) -> NodeId {
        self.mk(if value { Node::True } else { Node::False })
    }

    fn and(&mut self, a: NodeId, b: NodeId) -> NodeId {
        match (self.node(a), self.node(b)) {
            (Node::False, _) | (_, Node::False) => self.constant(false),
            (Node::True, _) => b,
            (_, Node::True) => a,
            _ if a == b => a,
            _ => self.mk(Node::And(a.min(b), a.max(b))),
        }
    }

    fn or(&mut self, a: NodeId, b: NodeId) -> NodeId {
        match (self.node(a), self.node(b)) {
            (Node::True, _) | (_, Node::True) => self.constant(true),
            (Node::False, _) => b,
            (_, Node::False) => a,
            _ if a == b => a,
            _ => self.mk(Node::Or(a.min(b), a.max(b))),
        }
    }

    fn next(&mut self, a: NodeId) -> NodeId {
        match self.node(a) {
            Node::True | Node::False => a,
            _ => self.mk(Node::Next(a)),
        }
    }

    fn eventually(&mut self, a: NodeId) -> NodeId {
        match self.node(a) {
            Node::True | Node::False | Node::Eventually(_) => a,
            _ => self.mk(Node::Eventually(a)),
        }
    }

    fn until(&mut self, a: NodeId, b: NodeId) -> NodeId {
        match (self.node(a), self.node(b)) {
            (_, Node::True | Node::False) | (Node::False, _) => b,
            (Node::True, _) => self.eventually(b),
            _ if a == b => b,
            _ => self.mk(Node::Until(a, b)),
        }
    }

    /// Interns a negation-normal-form formula whose propositions are all in sorted `props`.
    pub(crate) fn intern(
        &mut self,
        f: &Formula,
        props: &[String],
    ) -> Result<NodeId, AutomatonError> {
        let outside = || AutomatonError::NotCoSafe {
            formula: f.to_string(),
        };
        let literal = |name: &str, positive: bool| -> Result<Node, AutomatonError> {
            let prop = props
                .binary_search_by(|p| p.as_str().cmp(name))
                .map_err(|_| outside())?;
            let prop = u8::try_from(prop).map_err(|_| outside())?;
            Ok(Node::Lit { prop, positive })
        };
        Ok(match &f.kind {
            FormulaKind::True => self.constant(true),
            FormulaKind::False => self.constant(false),
            FormulaKind::Prop(name) => {
                let node = literal(name, true)?;
                self.mk(node)
            }
            FormulaKind::Unary(UnaryOp::Not, operand) => match &operand.kind {
                FormulaKind::Prop(name) => {
                    let node = literal(name, false)?;
                    self.mk(node)
                }
                _ => return Err(outside()),
            },
            FormulaKind::Unary(UnaryOp::Next, operand) => {
                let a = self.intern(operand, props)?;
                self.next(a)
            }
            FormulaKind::Unary(UnaryOp::Eventually, operand) => {
                let a = self.intern(operand, props)?;
                self.eventually(a)
            }
            FormulaKind::Binary(
                op @ (BinaryOp::And | BinaryOp::Or | BinaryOp::Until),
                lhs,
                rhs,
            ) => {
                let a = self.intern(lhs, props)?;
                let b = self.intern(rhs, props)?;
                match op {
                    BinaryOp::And => self.and(a, b),
                    BinaryOp::Or => self.or(a, b),
                    _ => self.until(a, b),
                }
            }
            _ => return Err(outside()),
        })
    }

    /// The propositions that progressing `dnf` reads.
    pub(crate) fn now_mask(&self, dnf: &Dnf) -> u64 {
        dnf.0
            .iter()
            .flatten()
            .fold(0, |mask, &atom| mask | self.now_of(atom))
    }

    fn is_contradictory(&self, clause: &[NodeId]) -> bool {
        clause.iter().any(|&id| match self.node(id) {
            Node::Lit {
                prop,
                positive: true,
            } => self
                .index
                .get(&Node::Lit {
                    prop,
                    positive: false,
                })
                .is_some_and(|negated| clause.binary_search(negated).is_ok()),
            _ => false,
        })
    }

    /// Canonical form: sorted deduplicated clauses, contradictions dropped, supersets absorbed.
    fn normalize(&self, mut clauses: Vec<Vec<NodeId>>) -> Result<Dnf, AutomatonError> {
        for clause in &mut clauses {
            clause.sort_unstable();
            clause.dedup();
        }
        clauses.retain(|clause| !self.is_contradictory(clause));
        clauses.sort_unstable_by(|a, b| a.len().cmp(&b.len()).then_with(|| a.cmp(b)));
        clauses.dedup();
        let mut kept: Vec<Vec<NodeId>> = Vec::new();
        for clause in clauses {
            if !kept.iter().any(|small| is_subset(small, &clause)) {
                kept.push(clause);
            }
        }
        if kept.len() > MAX_CLAUSES {
            return Err(AutomatonError::ResidualTooLarge { limit: MAX_CLAUSES });
        }
        Ok(Dnf(kept))
    }

    fn dnf_or(&self, a: Dnf, b: Dnf) -> Result<Dnf, AutomatonError> {
        if a.is_true() || b.is_false() {
            return Ok(a);
        }
        if b.is_true() || a.is_false() {
            return Ok(b);
        }
        let mut clauses = a.0;
        clauses.extend(b.0);
        self.normalize(clauses)
    }

    fn dnf_and(&self, a: &Dnf, b: &Dnf) -> Result<Dnf, AutomatonError> {
        if a.is_true() || b.is_false() {
            return Ok(b.clone());
        }
        if b.is_true() || a.is_false() {
            return Ok(a.clone());
        }
        if a.0.len().saturating_mul(b.0.len()) > MAX_CLAUSES * 4 {
            return Err(AutomatonError::ResidualTooLarge { limit: MAX_CLAUSES });
        }
        let clauses =
            a.0.iter()
                .flat_map(|x| {
                    b.0.iter()
                        .map(move |y| [x.as_slice(), y.as_slice()].concat())
                })
                .collect();
        self.normalize(clauses)
    }

    /// The normal form of node `id` (cached).
    pub(crate) fn dnf_of(&mut self, id: NodeId) -> Result<Dnf, AutomatonError> {
        if let Some(dnf) = self.dnf.get(&id) {
            return Ok(dnf.clone());
        }
        let dnf = match self.node(id) {
            Node::True => Dnf::truth(),
            Node::False => Dnf::falsity(),
            Node::And(a, b) => {
                let (a, b) = (self.dnf_of(a)?, self.dnf_of(b)?);
                self.dnf_and(&a, &b)?
            }
            Node::Or(a, b) => {
                let (a, b) = (self.dnf_of(a)?, self.dnf_of(b)?);
                self.dnf_or(a, b)?
            }
            Node::Lit { .. } | Node::Next(_) | Node::Until(..) | Node::Eventually(_) => {
                Dnf::atom(id)
            }
        };
        self.dnf.insert(id, dnf.clone());
        Ok(dnf)
    }

    /// Formula progression of one node by one letter (memoized per letter in `memo`):
    /// `prog(p) = [p ∈ σ]`, `prog(X φ) = φ`, `prog(φ U ψ) = prog(ψ) | (prog(φ) & φ U ψ)`,
    /// `prog(F φ) = prog(φ) | F φ`, Boolean operators pointwise.
    fn progress_node(
        &mut self,
        id: NodeId,
        letter: Letter,
        memo: &mut HashMap<NodeId, Dnf>,
    ) -> Result<Dnf, AutomatonError> {
        if let Some(done) = memo.get(&id) {
            return Ok(done.clone());
        }
        let result = match self.node(id) {
            Node::True => Dnf::truth(),
            Node::False => Dnf::falsity(),
            Node::Lit { prop, positive } => {
                if letter.contains(prop as usize) == positive {
                    Dnf::truth()
                } else {
                    Dnf::falsity()
                }
            }
            Node::And(a, b) => {
                let a = self.progress_node(a, letter, memo)?;
                let b = self.progress_node(b, letter, memo)?;
                self.dnf_and(&a, &b)?
            }
            Node::Or(a, b) => {
                let a = self.progress_node(a, letter, memo)?;
                let b = self.progress_node(b, letter, memo)?;
                self.dnf_or(a, b)?
            }
            Node::Next(a) => self.dnf_of(a)?,
            Node::Until(a, b) => {
                let now = self.progress_node(b, letter, memo)?;
                let hold = self.progress_node(a, letter, memo)?;
                let later = self.dnf_and(&hold, &Dnf::atom(id))?;
                self.dnf_or(now, later)?
            }
            Node::Eventually(a) => {
                let now = self.progress_node(a, letter, memo)?;
                self.dnf_or(now, Dnf::atom(id))?
            }
        };
        memo.insert(id, result.clone());
        Ok(result)
    }

    /// The residual of `dnf` after reading `letter`.
    pub(crate) fn progress(&mut self, dnf: &Dnf, letter: Letter) -> Result<Dnf, AutomatonError> {
        let mut memo = HashMap::new();
        let mut result = Dnf::falsity();
        for clause in &dnf.0 {
            let mut conjunction = Dnf::truth();
            for &atom in clause {
                let step = self.progress_node(atom, letter, &mut memo)?;
                conjunction = self.dnf_and(&conjunction, &step)?;
                if conjunction.is_false() {
                    break;
                }
            }
            result = self.dnf_or(result, conjunction)?;
            if result.is_true() {
                break;
            }
        }
        Ok(result)
    }

    /// Node `id` as a formula over `props` (synthetic spans).
    fn node_formula(&self, id: NodeId, props: &[String]) -> Formula {
        let sub = |child| Box::new(self.node_formula(child, props));
        let kind = match self.node(id) {
            Node::True => FormulaKind::True,
            Node::False => FormulaKind::False,
            Node::Lit { prop, positive } => {
                let name = props.get(prop as usize).cloned().unwrap_or_default();
                let atom = Formula::prop(name);
                if positive {
                    return atom;
                }
                FormulaKind::Unary(UnaryOp::Not, Box::new(atom))
            }
            Node::And(a, b) => FormulaKind::Binary(BinaryOp::And, sub(a), sub(b)),
            Node::Or(a, b) => FormulaKind::Binary(BinaryOp::Or, sub(a), sub(b)),
            Node::Next(a) => FormulaKind::Unary(UnaryOp::Next, sub(a)),
            Node::Until(a, b) => FormulaKind::Binary(BinaryOp::Until, sub(a), sub(b)),
            Node::Eventually(a) => FormulaKind::Unary(UnaryOp::Eventually, sub(a)),
        };
        Formula::new(kind, super::Span::SYNTHETIC, super::Span::SYNTHETIC)
    }

    /// A residual as a formula: clauses joined by `|`, atoms by `&`.
    pub(crate) fn dnf_formula(&self, dnf: &Dnf, props: &[String]) -> Formula {
        let clause_formula = |clause: &Vec<NodeId>| {
            clause
                .iter()
                .map(|&atom| self.node_formula(atom, props))
                .reduce(|a, b| Formula::binary(BinaryOp::And, a, b))
                .unwrap_or_else(|| Formula::constant(true))
        };
        dnf.0
            .iter()
            .map(clause_formula)
            .reduce(|a, b| Formula::binary(BinaryOp::Or, a, b))
            .unwrap_or_else(|| Formula::constant(false))
    }
}
