//! Abstract syntax of LTL formulas. Every node remembers where it came from in the source text.

use std::collections::BTreeSet;
use std::fmt;

/// A region of the source text: byte offsets `start..end` plus the 1-based character column of
/// `start`, so that errors can name a column without the source at hand.
///
/// Nodes that were not parsed from text (automaton residuals, hand-built formulas) carry
/// [`Span::SYNTHETIC`], whose column is 0.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct Span {
    /// Byte offset of the first byte.
    pub start: usize,
    /// Byte offset one past the last byte.
    pub end: usize,
    /// 1-based column, counted in characters, of `start` (0 for synthetic nodes).
    pub column: usize,
}

impl Span {
    /// The span of a node that did not come from source text.
    pub const SYNTHETIC: Span = Span {
        start: 0,
        end: 0,
        column: 0,
    };

    /// The smallest span covering `self` and `other` (column taken from the earlier one).
    pub fn to(self, other: Span) -> Span {
        let first = if self.start <= other.start {
            self
        } else {
            other
        };
        Span {
            start: first.start,
            end: self.end.max(other.end),
            column: first.column,
        }
    }
}

/// Prefix operators: `!`, `X` (next), `F`/`<>` (eventually), `G`/`[]` (always).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum UnaryOp {
    /// `!φ`
    Not,
    /// `X φ`: φ holds at the next position.
    Next,
    /// `F φ`: φ holds now or later.
    Eventually,
    /// `G φ`: φ holds now and forever.
    Always,
}

/// Infix operators.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum BinaryOp {
    /// `φ & ψ`
    And,
    /// `φ | ψ`
    Or,
    /// `φ -> ψ`
    Implies,
    /// `φ <-> ψ`
    Iff,
    /// `φ U ψ`: ψ eventually holds and φ holds until then.
    Until,
    /// `φ R ψ`: ψ holds until and including the first position where φ holds (forever if never).
    Release,
}

/// The shape of one formula node.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum FormulaKind {
    /// `true`
    True,
    /// `false`
    False,
    /// An atomic proposition, e.g. `patrol_s1`.
    Prop(String),
    /// A prefix operator applied to one operand.
    Unary(UnaryOp, Box<Formula>),
    /// An infix operator applied to two operands.
    Binary(BinaryOp, Box<Formula>, Box<Formula>),
}

/// An LTL formula node with its source spans.
///
/// Equality compares the structure only and ignores spans, so a formula equals the re-parse of
/// its [`Display`](fmt::Display) form.
#[derive(Debug, Clone)]
pub struct Formula {
    /// What the node is.
    pub kind: FormulaKind,
    /// The source text of the whole node, operands and enclosing parentheses included.
    pub span: Span,
    /// The source text of the node's operator token; equal to `span` for leaves.
    pub op_span: Span,
}

impl PartialEq for Formula {
    fn eq(&self, other: &Self) -> bool {
        self.kind == other.kind
    }
}

impl Eq for Formula {}

/// Binding strength used by the printer; larger binds tighter (matches the parser).
const PREC_IFF: u8 = 1;
const PREC_IMPLIES: u8 = 2;
const PREC_OR: u8 = 3;
const PREC_AND: u8 = 4;
const PREC_UNTIL: u8 = 5;
const PREC_UNARY: u8 = 6;
const PREC_ATOM: u8 = 7;

impl UnaryOp {
    /// The canonical spelling.
    pub fn symbol(self) -> &'static str {
        match self {
            UnaryOp::Not => "!",
            UnaryOp::Next => "X",
            UnaryOp::Eventually => "F",
            UnaryOp::Always => "G",
        }
    }
}

impl BinaryOp {
    /// The canonical spelling.
    pub fn symbol(self) -> &'static str {
        match self {
            BinaryOp::And => "&",
            BinaryOp::Or => "|",
            BinaryOp::Implies => "->",
            BinaryOp::Iff => "<->",
            BinaryOp::Until => "U",
            BinaryOp::Release => "R",
        }
    }

    fn precedence(self) -> u8 {
        match self {
            BinaryOp::Iff => PREC_IFF,
            BinaryOp::Implies => PREC_IMPLIES,
            BinaryOp::Or => PREC_OR,
            BinaryOp::And => PREC_AND,
            BinaryOp::Until | BinaryOp::Release => PREC_UNTIL,
        }
    }

    /// Whether `a op b op c` groups as `a op (b op c)`.
    pub fn is_right_associative(self) -> bool {
        matches!(
            self,
            BinaryOp::Implies | BinaryOp::Until | BinaryOp::Release
        )
    }
}

impl Formula {
    /// A node with the given shape and spans.
    pub fn new(kind: FormulaKind, span: Span, op_span: Span) -> Self {
        Formula {
            kind,
            span,
            op_span,
        }
    }

    /// A synthetic `true` or `false`.
    pub fn constant(value: bool) -> Self {
        let kind = if value {
            FormulaKind::True
        } else {
            FormulaKind::False
        };
        Formula::new(kind, Span::SYNTHETIC, Span::SYNTHETIC)
    }

    /// A synthetic proposition.
    pub fn prop(name: impl Into<String>) -> Self {
        Formula::new(
            FormulaKind::Prop(name.into()),
            Span::SYNTHETIC,
            Span::SYNTHETIC,
        )
    }

    /// A synthetic prefix-operator node.
    pub fn unary(op: UnaryOp, operand: Formula) -> Self {
        Formula::new(
            FormulaKind::Unary(op, Box::new(operand)),
            Span::SYNTHETIC,
            Span::SYNTHETIC,
        )
    }

    /// A synthetic infix-operator node.
    pub fn binary(op: BinaryOp, lhs: Formula, rhs: Formula) -> Self {
        Formula::new(
            FormulaKind::Binary(op, Box::new(lhs), Box::new(rhs)),
            Span::SYNTHETIC,
            Span::SYNTHETIC,
        )
    }

    /// The propositions occurring in the formula, sorted and without duplicates.
    pub fn propositions(&self) -> Vec<String> {
        let mut found = BTreeSet::new();
        self.collect_propositions(&mut found);
        found.into_iter().map(str::to_owned).collect()
    }

    /// Every occurrence of a proposition with its span, in source order.
    pub fn proposition_occurrences(&self) -> Vec<(&str, Span)> {
        let mut out = Vec::new();
        self.collect_occurrences(&mut out);
        out
    }

    fn collect_occurrences<'a>(&'a self, out: &mut Vec<(&'a str, Span)>) {
        match &self.kind {
            FormulaKind::True | FormulaKind::False => {}
            FormulaKind::Prop(name) => out.push((name, self.span)),
            FormulaKind::Unary(_, operand) => operand.collect_occurrences(out),
            FormulaKind::Binary(_, lhs, rhs) => {
                lhs.collect_occurrences(out);
                rhs.collect_occurrences(out);
            }
        }
    }

    fn collect_propositions<'a>(&'a self, found: &mut BTreeSet<&'a str>) {
        match &self.kind {
            FormulaKind::True | FormulaKind::False => {}
            FormulaKind::Prop(name) => {
                found.insert(name);
            }
            FormulaKind::Unary(_, operand) => operand.collect_propositions(found),
            FormulaKind::Binary(_, lhs, rhs) => {
                lhs.collect_propositions(found);
                rhs.collect_propositions(found);
            }
        }
    }

    /// Negation normal form: `!` only in front of propositions; `->` and `<->` expanded; `!F`,
    /// `!G`, `!U`, `!R`, `!X` pushed inwards through their duals. Spans of the original nodes are
    /// kept, so a `G` produced from `!F` still points at the `F`.
    ///
    /// Nested `<->` duplicate their operands, so the result can be exponentially larger;
    /// [`CoSafe::new`](super::CoSafe::new) refuses formulas whose normal form would be huge.
    pub fn to_nnf(&self) -> Formula {
        self.nnf(false)
    }

    fn nnf(&self, negate: bool) -> Formula {
        let rebuild = |kind| Formula::new(kind, self.span, self.op_span);
        match &self.kind {
            FormulaKind::True | FormulaKind::False => {
                let value = matches!(self.kind, FormulaKind::True) != negate;
                rebuild(if value {
                    FormulaKind::True
                } else {
                    FormulaKind::False
                })
            }
            FormulaKind::Prop(_) if negate => {
                rebuild(FormulaKind::Unary(UnaryOp::Not, Box::new(self.clone())))
            }
            FormulaKind::Prop(_) => self.clone(),
            FormulaKind::Unary(op, operand) => self.nnf_unary(*op, operand, negate),
            FormulaKind::Binary(op, lhs, rhs) => self.nnf_binary(*op, lhs, rhs, negate),
        }
    }

    fn nnf_unary(&self, op: UnaryOp, operand: &Formula, negate: bool) -> Formula {
        let op = match (op, negate) {
            (UnaryOp::Not, _) => return operand.nnf(!negate),
            (UnaryOp::Next, _) => UnaryOp::Next,
            (UnaryOp::Eventually, false) | (UnaryOp::Always, true) => UnaryOp::Eventually,
            (UnaryOp::Always, false) | (UnaryOp::Eventually, true) => UnaryOp::Always,
        };
        let kind = FormulaKind::Unary(op, Box::new(operand.nnf(negate)));
        Formula::new(kind, self.span, self.op_span)
    }

    fn nnf_binary(&self, op: BinaryOp, lhs: &Formula, rhs: &Formula, negate: bool) -> Formula {
        let node = |op, l: Formula, r: Formula| {
            Formula::new(
                FormulaKind::Binary(op, Box::new(l), Box::new(r)),
                self.span,
                self.op_span,
            )
        };
        match (op, negate) {
            (BinaryOp::And, false) | (BinaryOp::Or, true) => {
                node(BinaryOp::And, lhs.nnf(negate), rhs.nnf(negate))
            }
            (BinaryOp::Or, false) | (BinaryOp::And, true) => {
                node(BinaryOp::Or, lhs.nnf(negate), rhs.nnf(negate))
            }
            (BinaryOp::Until, false) | (BinaryOp::Release, true) => {
                node(BinaryOp::Until, lhs.nnf(negate), rhs.nnf(negate))
            }
            (BinaryOp::Release, false) | (BinaryOp::Until, true) => {
                node(BinaryOp::Release, lhs.nnf(negate), rhs.nnf(negate))
            }
            (BinaryOp::Implies, false) => node(BinaryOp::Or, lhs.nnf(true), rhs.nnf(false)),
            (BinaryOp::Implies, true) => node(BinaryOp::And, lhs.nnf(false), rhs.nnf(true)),
            (BinaryOp::Iff, _) => {
                // φ <-> ψ  ≡ (φ & ψ) | (!φ & !ψ);  !(φ <-> ψ) ≡ (φ & !ψ) | (!φ & ψ)
                let both = node(BinaryOp::And, lhs.nnf(false), rhs.nnf(negate));
                let neither = node(BinaryOp::And, lhs.nnf(true), rhs.nnf(!negate));
                node(BinaryOp::Or, both, neither)
            }
        }
    }

    fn precedence(&self) -> u8 {
        match &self.kind {
            FormulaKind::True | FormulaKind::False | FormulaKind::Prop(_) => PREC_ATOM,
            FormulaKind::Unary(..) => PREC_UNARY,
            FormulaKind::Binary(op, ..) => op.precedence(),
        }
    }
}

/// Writes `operand`, in parentheses when `needs_parens`.
fn write_operand(f: &mut fmt::Formatter<'_>, operand: &Formula, needs_parens: bool) -> fmt::Result {
    if needs_parens {
        write!(f, "({operand})")
    } else {
        write!(f, "{operand}")
    }
}

/// Canonical infix form with the fewest parentheses that re-parse to the same tree, e.g.
/// `F (monitor_a & !film_a & F film_a)`.
impl fmt::Display for Formula {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match &self.kind {
            FormulaKind::True => f.write_str("true"),
            FormulaKind::False => f.write_str("false"),
            FormulaKind::Prop(name) => f.write_str(name),
            FormulaKind::Unary(op, operand) => {
                f.write_str(op.symbol())?;
                if *op != UnaryOp::Not {
                    f.write_str(" ")?;
                }
                write_operand(f, operand, operand.precedence() < PREC_UNARY)
            }
            FormulaKind::Binary(op, lhs, rhs) => {
                let prec = op.precedence();
                let right = op.is_right_associative();
                let (lp, rp) = (lhs.precedence(), rhs.precedence());
                write_operand(f, lhs, lp < prec || (lp == prec && right))?;
                write!(f, " {} ", op.symbol())?;
                write_operand(f, rhs, rp < prec || (rp == prec && !right))
            }
        }
    }
}
