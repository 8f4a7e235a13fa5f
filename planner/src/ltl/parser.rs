//! Precedence-climbing parser for the infix LTL syntax.
//!
//! Binding, tightest first: prefix `! X F G` (also `<>`, `[]`), then `U`/`R` (right-associative),
//! `&`, `|`, `->` (right-associative), `<->` (left-associative). Chains are folded iteratively
//! and nesting is bounded, so no input can exhaust the stack.

use super::ast::{BinaryOp, Formula, FormulaKind, Span, UnaryOp};
use super::error::LtlError;
use super::lexer::{Tok, Token, end_span, lex};

/// The deepest formula tree (and parenthesis nesting) accepted.
pub(crate) const MAX_DEPTH: usize = 200;

/// A parsed subformula and the height of its tree.
struct Parsed {
    formula: Formula,
    depth: usize,
}

struct Parser<'a> {
    src: &'a str,
    tokens: Vec<Token>,
    pos: usize,
    parens: usize,
}

/// Parses `src` into a formula.
pub(crate) fn parse(src: &str) -> Result<Formula, LtlError> {
    let mut parser = Parser {
        src,
        tokens: lex(src)?,
        pos: 0,
        parens: 0,
    };
    let parsed = parser.iff()?;
    if let Some(token) = parser.peek_token() {
        let message = if token.tok == Tok::RParen {
            "unmatched ')'".to_owned()
        } else {
            format!(
                "unexpected {} after a complete formula (missing operator?)",
                parser.describe(token)
            )
        };
        return Err(LtlError::syntax(token.span.column, message));
    }
    Ok(parsed.formula)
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

impl Parser<'_> {
    fn peek_token(&self) -> Option<&Token> {
        self.tokens.get(self.pos)
    }

    fn text(&self, span: Span) -> &str {
        self.src.get(span.start..span.end).unwrap_or("")
    }

    fn describe(&self, token: &Token) -> String {
        format!("'{}'", self.text(token.span))
    }

    fn describe_next(&self) -> String {
        match self.peek_token() {
            Some(token) => self.describe(token),
            None => "end of input".to_owned(),
        }
    }

    fn next_column(&self) -> usize {
        match self.peek_token() {
            Some(token) => token.span.column,
            None => end_span(self.src).column,
        }
    }

    /// Consumes the next token if it is one of the binary operators in `ops`.
    fn eat_binary(&mut self, ops: &[BinaryOp]) -> Option<(BinaryOp, Span)> {
        let token = self.peek_token()?;
        let op = binary_op(&token.tok).filter(|op| ops.contains(op))?;
        let span = token.span;
        self.pos += 1;
        Some((op, span))
    }

    fn combine(
        &self,
        op: BinaryOp,
        op_span: Span,
        lhs: Parsed,
        rhs: Parsed,
    ) -> Result<Parsed, LtlError> {
        let depth = 1 + lhs.depth.max(rhs.depth);
        check_depth(depth, op_span)?;
        let span = lhs.formula.span.to(rhs.formula.span);
        let kind = FormulaKind::Binary(op, Box::new(lhs.formula), Box::new(rhs.formula));
        Ok(Parsed {
            formula: Formula::new(kind, span, op_span),
            depth,
        })
    }

    /// `a op b op c` grouped to the left.
    fn left_chain(
        &mut self,
        ops: &[BinaryOp],
        operand: fn(&mut Self) -> Result<Parsed, LtlError>,
    ) -> Result<Parsed, LtlError> {
        let mut lhs = operand(self)?;
        while let Some((op, op_span)) = self.eat_binary(ops) {
            let rhs = operand(self)?;
            lhs = self.combine(op, op_span, lhs, rhs)?;
        }
        Ok(lhs)
    }

    /// `a op b op c` grouped to the right, folded without recursion.
    fn right_chain(
        &mut self,
        ops: &[BinaryOp],
        operand: fn(&mut Self) -> Result<Parsed, LtlError>,
    ) -> Result<Parsed, LtlError> {
        let first = operand(self)?;
        let mut rest = Vec::new();
        while let Some(op) = self.eat_binary(ops) {
            rest.push((op, operand(self)?));
        }
        let Some((mut last_op, mut acc)) = rest.pop() else {
            return Ok(first);
        };
        while let Some((op, lhs)) = rest.pop() {
            acc = self.combine(last_op.0, last_op.1, lhs, acc)?;
            last_op = op;
        }
        self.combine(last_op.0, last_op.1, first, acc)
    }

    fn iff(&mut self) -> Result<Parsed, LtlError> {
        self.left_chain(&[BinaryOp::Iff], Self::implies)
    }

    fn implies(&mut self) -> Result<Parsed, LtlError> {
        self.right_chain(&[BinaryOp::Implies], Self::or)
    }

    fn or(&mut self) -> Result<Parsed, LtlError> {
        self.left_chain(&[BinaryOp::Or], Self::and)
    }

    fn and(&mut self) -> Result<Parsed, LtlError> {
        self.left_chain(&[BinaryOp::And], Self::until)
    }

    fn until(&mut self) -> Result<Parsed, LtlError> {
        self.right_chain(&[BinaryOp::Until, BinaryOp::Release], Self::unary)
    }

    /// Prefix operators, collected then folded innermost-first.
    fn unary(&mut self) -> Result<Parsed, LtlError> {
        let mut prefixes = Vec::new();
        while let Some(token) = self.peek_token() {
            let Some(op) = unary_op(&token.tok) else {
                break;
            };
            prefixes.push((op, token.span));
            self.pos += 1;
        }
        let mut acc = self.atom()?;
        while let Some((op, op_span)) = prefixes.pop() {
            let depth = acc.depth + 1;
            check_depth(depth, op_span)?;
            let span = op_span.to(acc.formula.span);
            let kind = FormulaKind::Unary(op, Box::new(acc.formula));
            acc = Parsed {
                formula: Formula::new(kind, span, op_span),
                depth,
            };
        }
        Ok(acc)
    }

    fn atom(&mut self) -> Result<Parsed, LtlError> {
        let Some(token) = self.peek_token().cloned() else {
            return Err(self.expected_formula());
        };
        let kind = match token.tok {
            Tok::True => FormulaKind::True,
            Tok::False => FormulaKind::False,
            Tok::Prop(name) => FormulaKind::Prop(name),
            Tok::LParen => return self.parenthesized(token.span),
            _ => return Err(self.expected_formula()),
        };
        self.pos += 1;
        Ok(Parsed {
            formula: Formula::new(kind, token.span, token.span),
            depth: 1,
        })
    }

    fn parenthesized(&mut self, open: Span) -> Result<Parsed, LtlError> {
        self.parens += 1;
        if self.parens > MAX_DEPTH {
            return Err(LtlError::syntax(
                open.column,
                format!("parentheses nested more than {MAX_DEPTH} deep"),
            ));
        }
        self.pos += 1;
        let mut inner = self.iff()?;
        match self.peek_token() {
            Some(token) if token.tok == Tok::RParen => {
                inner.formula.span = open.to(token.span);
                self.pos += 1;
            }
            _ => {
                return Err(LtlError::syntax(
                    self.next_column(),
                    format!(
                        "expected ')' to close the '(' at column {}, found {}",
                        open.column,
                        self.describe_next()
                    ),
                ));
            }
        }
        self.parens -= 1;
        Ok(inner)
    }

    /// "expected a formula after '&', found ')'" at the column of what was found.
    fn expected_formula(&self) -> LtlError {
        let after = match self.pos.checked_sub(1).and_then(|i| self.tokens.get(i)) {
            Some(previous) => format!(" after {}", self.describe(previous)),
            None => String::new(),
        };
        LtlError::syntax(
            self.next_column(),
            format!("expected a formula{after}, found {}", self.describe_next()),
        )
    }
}

fn check_depth(depth: usize, op_span: Span) -> Result<(), LtlError> {
    if depth > MAX_DEPTH {
        return Err(LtlError::syntax(
            op_span.column,
            format!("formula nested more than {MAX_DEPTH} levels deep"),
        ));
    }
    Ok(())
}
