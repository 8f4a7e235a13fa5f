//! Splits formula text into tokens, each with its span.

use super::ast::Span;
use super::error::LtlError;

/// The kinds of tokens of the infix syntax.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) enum Tok {
    True,
    False,
    Prop(String),
    Not,
    Next,
    Eventually,
    Always,
    Until,
    Release,
    And,
    Or,
    Implies,
    Iff,
    LParen,
    RParen,
}

/// A token and where it is.
#[derive(Debug, Clone)]
pub(crate) struct Token {
    pub tok: Tok,
    pub span: Span,
}

/// Walks the source one character at a time, tracking byte offset and column.
struct Cursor<'a> {
    src: &'a str,
    offset: usize,
    column: usize,
}

impl<'a> Cursor<'a> {
    fn peek(&self) -> Option<char> {
        self.src[self.offset..].chars().next()
    }

    fn peek_second(&self) -> Option<char> {
        self.src[self.offset..].chars().nth(1)
    }

    fn bump(&mut self) {
        if let Some(c) = self.peek() {
            self.offset += c.len_utf8();
            self.column += 1;
        }
    }

    fn here(&self) -> Span {
        Span {
            start: self.offset,
            end: self.offset,
            column: self.column,
        }
    }

    fn starts_with(&self, text: &str) -> bool {
        self.src[self.offset..].starts_with(text)
    }

    /// Consumes `len` ASCII characters as one token.
    fn take(&mut self, len: usize, tok: Tok) -> Token {
        let start = self.here();
        for _ in 0..len {
            self.bump();
        }
        Token {
            tok,
            span: Span {
                end: self.offset,
                ..start
            },
        }
    }
}

/// The column just past the last character: where "end of input" errors point.
pub(crate) fn end_span(src: &str) -> Span {
    Span {
        start: src.len(),
        end: src.len(),
        column: src.chars().count() + 1,
    }
}

fn is_prop_start(c: char) -> bool {
    c.is_ascii_lowercase() || c == '_'
}

fn is_prop_char(c: char) -> bool {
    c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_'
}

/// Tokenizes `src`; fails on the first character that starts no token.
pub(crate) fn lex(src: &str) -> Result<Vec<Token>, LtlError> {
    let mut cursor = Cursor {
        src,
        offset: 0,
        column: 1,
    };
    let mut tokens = Vec::new();
    while let Some(c) = cursor.peek() {
        if c.is_whitespace() {
            cursor.bump();
        } else if is_prop_start(c) {
            tokens.push(lex_word(&mut cursor));
        } else {
            tokens.push(lex_symbol(&mut cursor, c)?);
        }
    }
    Ok(tokens)
}

/// A lowercase word: `true`, `false` or a proposition.
fn lex_word(cursor: &mut Cursor<'_>) -> Token {
    let start = cursor.here();
    while cursor.peek().is_some_and(is_prop_char) {
        cursor.bump();
    }
    let text = &cursor.src[start.start..cursor.offset];
    let tok = match text {
        "true" => Tok::True,
        "false" => Tok::False,
        _ => Tok::Prop(text.to_owned()),
    };
    Token {
        tok,
        span: Span {
            end: cursor.offset,
            ..start
        },
    }
}

/// Operators and parentheses.
fn lex_symbol(cursor: &mut Cursor<'_>, c: char) -> Result<Token, LtlError> {
    let doubled = cursor.peek_second() == Some(c);
    let token = match c {
        '!' => cursor.take(1, Tok::Not),
        'X' => cursor.take(1, Tok::Next),
        'F' => cursor.take(1, Tok::Eventually),
        'G' => cursor.take(1, Tok::Always),
        'U' => cursor.take(1, Tok::Until),
        'R' => cursor.take(1, Tok::Release),
        '(' => cursor.take(1, Tok::LParen),
        ')' => cursor.take(1, Tok::RParen),
        '&' => cursor.take(if doubled { 2 } else { 1 }, Tok::And),
        '|' => cursor.take(if doubled { 2 } else { 1 }, Tok::Or),
        _ if cursor.starts_with("->") => cursor.take(2, Tok::Implies),
        _ if cursor.starts_with("<->") => cursor.take(3, Tok::Iff),
        _ if cursor.starts_with("<>") => cursor.take(2, Tok::Eventually),
        _ if cursor.starts_with("[]") => cursor.take(2, Tok::Always),
        _ => return Err(unexpected_character(cursor, c)),
    };
    Ok(token)
}

fn unexpected_character(cursor: &Cursor<'_>, c: char) -> LtlError {
    let hint = match c {
        '-' => " (did you mean '->'?)",
        '<' => " (did you mean '<->' or '<>'?)",
        '[' => " (did you mean '[]'?)",
        _ if c.is_ascii_uppercase() => {
            " (propositions are lowercase; the uppercase operators are F, G, X, U and R)"
        }
        _ => "",
    };
    LtlError::syntax(cursor.column, format!("unexpected character '{c}'{hint}"))
}
