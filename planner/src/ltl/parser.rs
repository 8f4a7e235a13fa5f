//! Operator-precedence (shunting-yard) parser for the infix LTL syntax.
//!
//! Binding, tightest first: prefix `! X F G` (also `<>`, `[]`), then `U`/`R` (right-associative),
//! `&`, `|`, `->` (right-associative), `<->` (left-associative). The parser keeps explicit
//! operand and operator stacks instead of recursing, and bounds the tree height, so no input
//! can exhaust the call stack here or in the recursive passes that follow.

use super::ast::{BinaryOp, Formula, FormulaKind, Span, UnaryOp};
use super::error::LtlError;
use super::lexer::{Tok, Token, end_span, lex};

/// The tallest formula tree (and deepest parenthesis nesting) accepted.
pub(crate) const MAX_DEPTH: usize = 200;

/// A parsed subformula and the height of its tree.
struct Parsed {
    formula: Formula,
    depth: usize,
}

/// An operator waiting for its operands.
#[derive(Debug, Clone, Copy)]
enum Pending {
    Unary(UnaryOp, Span),
    Binary(BinaryOp, Span),
    Paren(Span),
}

fn binary_op(tok: &Tok) -> Option<BinaryOp> {
    match tok {
        Tok::And => Some(BinaryOp::And),
        Tok::Or => Some(BinaryOp::Or),
        Tok::Implies => Some(BinaryOp::Implies),
        Tok::Iff => Some(BinaryOp::Iff),
        Tok::Until => Some(BinaryOp::Until),
        Tok::Release => Some(BinaryOp::Release),
        _ => None,
    }
}

fn unary_op(tok: &Tok) -> Option<UnaryOp> {
    match tok {
        Tok::Not => Some(UnaryOp::Not),
        Tok::Next => Some(UnaryOp::Next),
        Tok::Eventually => Some(UnaryOp::Eventually),
        Tok::Always => Some(UnaryOp::Always),
        _ => None,
    }
}

/// Binding power of infix operators (prefix operators bind tighter than all of them).
fn binding(op: BinaryOp) -> u8 {
    match op {
        BinaryOp::Iff => 1,
        BinaryOp::Implies => 2,
        BinaryOp::Or => 3,
        BinaryOp::And => 4,
        BinaryOp::Until | BinaryOp::Release => 5,
    }
}

struct Parser<'a> {
    src: &'a str,
    tokens: Vec<Token>,
    operands: Vec<Parsed>,
    pending: Vec<Pending>,
    open_parens: usize,
}

/// Parses `src` into a formula.
pub(crate) fn parse(src: &str) -> Result<Formula, LtlError> {
    let mut parser = Parser {
        src,
        tokens: lex(src)?,
        operands: Vec::new(),
        pending: Vec::new(),
        open_parens: 0,
    };
    parser.run()
}

impl Parser<'_> {
    fn run(&mut self) -> Result<Formula, LtlError> {
        let tokens = std::mem::take(&mut self.tokens);
        let mut expect_operand = true;
        for (index, token) in tokens.iter().enumerate() {
            let previous = index.checked_sub(1).and_then(|i| tokens.get(i));
            expect_operand = if expect_operand {
                self.operand_position(token, previous)?
            } else {
                self.operator_position(token)?
            };
        }
        if expect_operand {
            let previous = tokens.last();
            return Err(self.expected_formula(None, previous));
        }
        while let Some(top) = self.pending.pop() {
            if let Pending::Paren(open) = top {
                return Err(self.unclosed(open, None));
            }
            self.reduce(top)?;
        }
        match (self.operands.pop(), self.operands.is_empty()) {
            (Some(parsed), true) => Ok(parsed.formula),
            _ => Err(LtlError::syntax(
                1,
                "internal parser error: unbalanced operands",
            )),
        }
    }

    /// Where a formula must start; returns whether an operand is still expected.
    fn operand_position(
        &mut self,
        token: &Token,
        previous: Option<&Token>,
    ) -> Result<bool, LtlError> {
        let kind = match &token.tok {
            Tok::True => FormulaKind::True,
            Tok::False => FormulaKind::False,
            Tok::Prop(name) => FormulaKind::Prop(name.clone()),
            Tok::LParen => {
                self.open_parens += 1;
                if self.open_parens > MAX_DEPTH {
                    return Err(LtlError::syntax(
                        token.span.column,
                        format!("parentheses nested more than {MAX_DEPTH} deep"),
                    ));
                }
                self.pending.push(Pending::Paren(token.span));
                return Ok(true);
            }
            tok => match unary_op(tok) {
                Some(op) => {
                    self.pending.push(Pending::Unary(op, token.span));
                    return Ok(true);
                }
                None => return Err(self.expected_formula(Some(token), previous)),
            },
        };
        self.operands.push(Parsed {
            formula: Formula::new(kind, token.span, token.span),
            depth: 1,
        });
        Ok(false)
    }

    /// After a complete operand; returns whether an operand is expected next.
    fn operator_position(&mut self, token: &Token) -> Result<bool, LtlError> {
        if token.tok == Tok::RParen {
            self.close_paren(token.span)?;
            return Ok(false);
        }
        let Some(op) = binary_op(&token.tok) else {
            return Err(self.missing_operator(token));
        };
        let (power, right) = (binding(op), op.is_right_associative());
        while let Some(&top) = self.pending.last() {
            let reduce = match top {
                Pending::Paren(_) => false,
                Pending::Unary(..) => true,
                Pending::Binary(other, _) => {
                    binding(other) > power || (binding(other) == power && !right)
                }
            };
            if !reduce {
                break;
            }
            self.pending.pop();
            self.reduce(top)?;
        }
        self.pending.push(Pending::Binary(op, token.span));
        Ok(true)
    }

    fn close_paren(&mut self, close: Span) -> Result<(), LtlError> {
        loop {
            match self.pending.pop() {
                Some(Pending::Paren(open)) => {
                    self.open_parens -= 1;
                    if let Some(inner) = self.operands.last_mut() {
                        inner.formula.span = open.to(close);
                    }
                    return Ok(());
                }
                Some(top) => self.reduce(top)?,
                None => return Err(LtlError::syntax(close.column, "unmatched ')'")),
            }
        }
    }

    /// Applies a pending operator to the operands on top of the stack.
    fn reduce(&mut self, op: Pending) -> Result<(), LtlError> {
        let internal = || LtlError::syntax(1, "internal parser error: missing operand");
        let combined = match op {
            Pending::Unary(op, op_span) => {
                let operand = self.operands.pop().ok_or_else(internal)?;
                let span = op_span.to(operand.formula.span);
                let kind = FormulaKind::Unary(op, Box::new(operand.formula));
                node(kind, span, op_span, operand.depth + 1)?
            }
            Pending::Binary(op, op_span) => {
                let rhs = self.operands.pop().ok_or_else(internal)?;
                let lhs = self.operands.pop().ok_or_else(internal)?;
                let span = lhs.formula.span.to(rhs.formula.span);
                let depth = 1 + lhs.depth.max(rhs.depth);
                let kind = FormulaKind::Binary(op, Box::new(lhs.formula), Box::new(rhs.formula));
                node(kind, span, op_span, depth)?
            }
            Pending::Paren(open) => return Err(self.unclosed(open, None)),
        };
        self.operands.push(combined);
        Ok(())
    }

    fn describe(&self, token: Option<&Token>) -> String {
        match token {
            Some(token) => format!(
                "'{}'",
                self.src.get(token.span.start..token.span.end).unwrap_or("")
            ),
            None => "end of input".to_owned(),
        }
    }

    fn column(&self, token: Option<&Token>) -> usize {
        token.map_or_else(|| end_span(self.src).column, |t| t.span.column)
    }

    /// "expected a formula after '&', found ')'", at the column of what was found.
    fn expected_formula(&self, found: Option<&Token>, previous: Option<&Token>) -> LtlError {
        let after = match previous {
            Some(previous) => format!(" after {}", self.describe(Some(previous))),
            None => String::new(),
        };
        LtlError::syntax(
            self.column(found),
            format!("expected a formula{after}, found {}", self.describe(found)),
        )
    }

    fn unclosed(&self, open: Span, found: Option<&Token>) -> LtlError {
        LtlError::syntax(
            self.column(found),
            format!(
                "expected ')' to close the '(' at column {}, found {}",
                open.column,
                self.describe(found)
            ),
        )
    }

    /// A token that cannot follow a complete operand.
    fn missing_operator(&self, token: &Token) -> LtlError {
        let open = self.pending.iter().rev().find_map(|p| match p {
            Pending::Paren(open) => Some(*open),
            _ => None,
        });
        match open {
            Some(open) => self.unclosed(open, Some(token)),
            None => LtlError::syntax(
                token.span.column,
                format!(
                    "unexpected {} after a complete formula (missing operator?)",
                    self.describe(Some(token))
                ),
            ),
        }
    }
}

/// A new node, refused when the tree would be taller than [`MAX_DEPTH`].
fn node(kind: FormulaKind, span: Span, op_span: Span, depth: usize) -> Result<Parsed, LtlError> {
    if depth > MAX_DEPTH {
        return Err(LtlError::syntax(
            op_span.column,
            format!("formula nested more than {MAX_DEPTH} levels deep"),
        ));
    }
    Ok(Parsed {
        formula: Formula::new(kind, span, op_span),
        depth,
    })
}
