//! Tokenizer and parser for `.lcm` files.
//!
//! Grammar accepted (the subset of lcm-gen's language that carries data):
//!
//! ```text
//! file     := [ "package" NAME ";" ] { struct }
//! struct   := "struct" NAME "{" { const | member } "}" [ ";" ]
//! const    := "const" TYPE NAME "=" VALUE { "," NAME "=" VALUE } ";"
//! member   := TYPE NAME { "[" (INT | NAME) "]" } { "," NAME { "[" ... "]" } } ";"
//! ```
//!
//! Comments are `// ...` and `/* ... */`. A comment block directly above a
//! declaration, or a `//` comment on the same line after it, becomes that
//! declaration's documentation. `enum` (deprecated in LCM) is rejected.

use super::{Constant, Dim, Member, MemberType, Struct, TypeName, is_primitive, parse_int_literal};
use std::fmt;

/// A syntax error with its position.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct ParseError {
    /// File being parsed.
    pub file: String,
    /// 1-based line.
    pub line: usize,
    /// 1-based column.
    pub col: usize,
    /// What was expected or found.
    pub message: String,
}

impl fmt::Display for ParseError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{}:{}:{}: {}",
            self.file, self.line, self.col, self.message
        )
    }
}

impl std::error::Error for ParseError {}

#[derive(Debug, Clone, PartialEq)]
enum Tok {
    Word(String),
    Number(String),
    Punct(char),
}

#[derive(Debug, Clone)]
struct Token {
    tok: Tok,
    line: usize,
    col: usize,
}

#[derive(Debug, Clone)]
struct Comment {
    text: String,
    line: usize,
    end_line: usize,
    /// A token precedes the comment on its first line.
    trailing: bool,
}

fn tokenize(src: &str, file: &str) -> Result<(Vec<Token>, Vec<Comment>), ParseError> {
    let chars: Vec<char> = src.chars().collect();
    let mut toks = Vec::new();
    let mut comments = Vec::new();
    let (mut i, mut line, mut col) = (0usize, 1usize, 1usize);
    let mut last_tok_line = 0usize;
    let err = |line, col, message: String| ParseError {
        file: file.to_string(),
        line,
        col,
        message,
    };
    while i < chars.len() {
        let c = chars[i];
        if c == '\n' {
            i += 1;
            line += 1;
            col = 1;
            continue;
        }
        if c.is_whitespace() {
            i += 1;
            col += 1;
            continue;
        }
        if c == '/' && chars.get(i + 1) == Some(&'/') {
            let start = i + 2;
            let mut j = start;
            while j < chars.len() && chars[j] != '\n' {
                j += 1;
            }
            let text: String = chars[start..j].iter().collect();
            comments.push(Comment {
                text: text.trim_start_matches('/').trim().to_string(),
                line,
                end_line: line,
                trailing: last_tok_line == line,
            });
            col += j - i;
            i = j;
            continue;
        }
        if c == '/' && chars.get(i + 1) == Some(&'*') {
            let (sline, scol) = (line, col);
            let mut j = i + 2;
            let mut text = String::new();
            loop {
                if j + 1 >= chars.len() {
                    return Err(err(sline, scol, "unterminated /* comment".into()));
                }
                if chars[j] == '*' && chars[j + 1] == '/' {
                    break;
                }
                if chars[j] == '\n' {
                    line += 1;
                    col = 0;
                }
                text.push(chars[j]);
                col += 1;
                j += 1;
            }
            let cleaned: Vec<String> = text
                .lines()
                .map(|l| l.trim().trim_start_matches('*').trim().to_string())
                .collect();
            let cleaned = cleaned.join("\n").trim().to_string();
            comments.push(Comment {
                text: cleaned,
                line: sline,
                end_line: line,
                trailing: last_tok_line == sline,
            });
            col += 2;
            i = j + 2;
            continue;
        }
        let (tline, tcol) = (line, col);
        if c.is_ascii_alphabetic() || c == '_' {
            let mut j = i;
            while j < chars.len()
                && (chars[j].is_ascii_alphanumeric() || chars[j] == '_' || chars[j] == '.')
            {
                j += 1;
            }
            toks.push(Token {
                tok: Tok::Word(chars[i..j].iter().collect()),
                line: tline,
                col: tcol,
            });
            col += j - i;
            i = j;
        } else if c.is_ascii_digit()
            || ((c == '-' || c == '+' || c == '.')
                && chars
                    .get(i + 1)
                    .is_some_and(|d| d.is_ascii_digit() || *d == '.'))
        {
            let mut j = i + 1;
            while j < chars.len() {
                let d = chars[j];
                let exp_sign = (d == '-' || d == '+')
                    && matches!(chars[j - 1], 'e' | 'E')
                    && !chars[i..j].iter().any(|x| *x == 'x' || *x == 'X');
                if d.is_ascii_alphanumeric() || d == '.' || exp_sign {
                    j += 1;
                } else {
                    break;
                }
            }
            toks.push(Token {
                tok: Tok::Number(chars[i..j].iter().collect()),
                line: tline,
                col: tcol,
            });
            col += j - i;
            i = j;
        } else if "{}[];,=".contains(c) {
            toks.push(Token {
                tok: Tok::Punct(c),
                line: tline,
                col: tcol,
            });
            i += 1;
            col += 1;
        } else {
            return Err(err(line, col, format!("unexpected character {c:?}")));
        }
        last_tok_line = line;
    }
    Ok((toks, comments))
}

struct Parser<'a> {
    toks: Vec<Token>,
    comments: Vec<Comment>,
    pos: usize,
    file: &'a str,
    package: String,
    /// Line of the last token consumed (for end-of-file errors and docs).
    last_line: usize,
}

impl Parser<'_> {
    fn err_at(&self, t: Option<&Token>, message: String) -> ParseError {
        let (line, col) = t.map(|t| (t.line, t.col)).unwrap_or((self.last_line, 1));
        ParseError {
            file: self.file.to_string(),
            line,
            col,
            message,
        }
    }

    fn peek(&self) -> Option<&Token> {
        self.toks.get(self.pos)
    }

    fn next(&mut self) -> Result<Token, ParseError> {
        match self.toks.get(self.pos).cloned() {
            Some(t) => {
                self.pos += 1;
                self.last_line = t.line;
                Ok(t)
            }
            None => Err(self.err_at(None, "unexpected end of file".into())),
        }
    }

    fn word(&mut self, what: &str) -> Result<(String, Token), ParseError> {
        let t = self.next()?;
        match &t.tok {
            Tok::Word(w) => Ok((w.clone(), t)),
            other => Err(self.err_at(Some(&t), format!("expected {what}, found {}", show(other)))),
        }
    }

    fn ident(&mut self, what: &str) -> Result<(String, Token), ParseError> {
        let (w, t) = self.word(what)?;
        if w.contains('.') || w.starts_with(|c: char| c.is_ascii_digit()) {
            return Err(self.err_at(Some(&t), format!("`{w}` is not a valid {what}")));
        }
        Ok((w, t))
    }

    fn punct(&mut self, p: char) -> Result<Token, ParseError> {
        let t = self.next()?;
        if t.tok == Tok::Punct(p) {
            Ok(t)
        } else {
            Err(self.err_at(Some(&t), format!("expected `{p}`, found {}", show(&t.tok))))
        }
    }

    fn eat_punct(&mut self, p: char) -> bool {
        if self.peek().is_some_and(|t| t.tok == Tok::Punct(p)) {
            self.pos += 1;
            true
        } else {
            false
        }
    }

    /// Comments directly above `line` (a contiguous block, not trailing).
    fn leading_doc(&self, line: usize) -> Option<String> {
        let mut parts = Vec::new();
        let mut next_line = line;
        for c in self.comments.iter().rev() {
            if c.end_line >= line {
                continue;
            }
            if c.trailing || c.end_line + 1 < next_line {
                break;
            }
            parts.push(c.text.clone());
            next_line = c.line;
        }
        parts.reverse();
        let text = parts.join("\n").trim().to_string();
        (!text.is_empty()).then_some(text)
    }

    fn trailing_doc(&self, line: usize) -> Option<String> {
        self.comments
            .iter()
            .find(|c| c.trailing && c.line == line && !c.text.is_empty())
            .map(|c| c.text.clone())
    }

    fn doc_for(&self, first_line: usize, last_line: usize) -> Option<String> {
        match (self.leading_doc(first_line), self.trailing_doc(last_line)) {
            (Some(a), Some(b)) => Some(format!("{a}\n{b}")),
            (a, b) => a.or(b),
        }
    }

    fn resolve_type(&self, w: &str) -> MemberType {
        if is_primitive(w) {
            return MemberType::Primitive(w.to_string());
        }
        match w.rsplit_once('.') {
            Some((pkg, name)) => MemberType::Struct(TypeName {
                package: pkg.to_string(),
                name: name.to_string(),
            }),
            None => MemberType::Struct(TypeName {
                package: self.package.clone(),
                name: w.to_string(),
            }),
        }
    }

    fn parse_struct(&mut self, kw: &Token) -> Result<Struct, ParseError> {
        let (name, _) = self.ident("struct name")?;
        self.punct('{')?;
        let mut s = Struct {
            name: TypeName {
                package: self.package.clone(),
                name,
            },
            members: Vec::new(),
            constants: Vec::new(),
            doc: self.leading_doc(kw.line),
            file: self.file.to_string(),
            line: kw.line,
        };
        loop {
            if self.eat_punct('}') {
                break;
            }
            let (w, first) = self.word("member type, `const` or `}`")?;
            if w == "const" {
                let (ty, tt) = self.word("constant type")?;
                if !is_primitive(&ty) {
                    return Err(
                        self.err_at(Some(&tt), format!("constant type `{ty}` is not primitive"))
                    );
                }
                let mut pending = Vec::new();
                loop {
                    let (name, nt) = self.ident("constant name")?;
                    self.punct('=')?;
                    let vt = self.next()?;
                    let value_text = match &vt.tok {
                        Tok::Number(n) => n.clone(),
                        other => {
                            return Err(self.err_at(
                                Some(&vt),
                                format!("expected constant value, found {}", show(other)),
                            ));
                        }
                    };
                    pending.push((name, value_text, nt.line));
                    if !self.eat_punct(',') {
                        break;
                    }
                }
                let end = self.punct(';')?;
                let doc = self.doc_for(first.line, end.line);
                for (name, value_text, line) in pending {
                    s.constants.push(Constant {
                        name,
                        ty: ty.clone(),
                        value_text,
                        doc: doc.clone(),
                        line,
                    });
                }
                continue;
            }
            if w == "struct" || w == "enum" || w == "package" {
                return Err(self.err_at(
                    Some(&first),
                    format!("`{w}` is not allowed inside a struct"),
                ));
            }
            let ty = self.resolve_type(&w);
            let mut pending = Vec::new();
            loop {
                let (name, nt) = self.ident("member name")?;
                let mut dims = Vec::new();
                while self.eat_punct('[') {
                    let dt = self.next()?;
                    let dim = match &dt.tok {
                        Tok::Number(n) => {
                            let v = parse_int_literal(n)
                                .filter(|v| *v >= 0 && *v <= u32::MAX as i128)
                                .ok_or_else(|| {
                                    self.err_at(Some(&dt), format!("bad array size `{n}`"))
                                })?;
                            Dim::Const {
                                size: v as u64,
                                text: n.clone(),
                            }
                        }
                        Tok::Word(v) if !v.contains('.') => Dim::Var(v.clone()),
                        other => {
                            return Err(self.err_at(
                                Some(&dt),
                                format!("expected array size, found {}", show(other)),
                            ));
                        }
                    };
                    dims.push(dim);
                    self.punct(']')?;
                }
                pending.push((name, dims, nt.line));
                if !self.eat_punct(',') {
                    break;
                }
            }
            let end = self.punct(';')?;
            let doc = self.doc_for(first.line, end.line);
            for (name, dims, line) in pending {
                s.members.push(Member {
                    name,
                    ty: ty.clone(),
                    dims,
                    doc: doc.clone(),
                    line,
                });
            }
        }
        self.eat_punct(';');
        Ok(s)
    }
}

fn show(t: &Tok) -> String {
    match t {
        Tok::Word(w) => format!("`{w}`"),
        Tok::Number(n) => format!("number `{n}`"),
        Tok::Punct(p) => format!("`{p}`"),
    }
}

/// Parse one `.lcm` source. `file` is used in error messages only.
pub(crate) fn parse_file(src: &str, file: &str) -> Result<Vec<Struct>, ParseError> {
    let (toks, comments) = tokenize(src, file)?;
    let mut p = Parser {
        toks,
        comments,
        pos: 0,
        file,
        package: String::new(),
        last_line: 1,
    };
    let mut out = Vec::new();
    let mut seen_struct = false;
    while p.peek().is_some() {
        let (w, t) = p.word("`package` or `struct`")?;
        match w.as_str() {
            "package" if !seen_struct && p.package.is_empty() => {
                let (pkg, pt) = p.word("package name")?;
                if pkg
                    .split('.')
                    .any(|part| part.is_empty() || part.starts_with(|c: char| c.is_ascii_digit()))
                {
                    return Err(p.err_at(Some(&pt), format!("bad package name `{pkg}`")));
                }
                p.package = pkg;
                p.punct(';')?;
            }
            "struct" => {
                seen_struct = true;
                out.push(p.parse_struct(&t)?);
            }
            "enum" => {
                return Err(p.err_at(
                    Some(&t),
                    "`enum` is not supported (deprecated in LCM)".into(),
                ));
            }
            _ => {
                return Err(p.err_at(
                    Some(&t),
                    format!("expected `package` or `struct`, found `{w}`"),
                ));
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_members_consts_dims_and_docs() {
        let src = "// file comment\n\npackage umbrella;\n\n/** A pose. */\nstruct pose_t {\n  const int8_t A = 1, B = -2;\n  const double PI = 3.14e0;\n  // when\n  int64_t utime; // microseconds\n  double xyz[3];\n  int32_t n;\n  float m[n][3], k[n];\n  other.thing_t t;\n  inner_t i;\n};\n";
        let s = parse_file(src, "x.lcm").unwrap();
        assert_eq!(s.len(), 1);
        let s = &s[0];
        assert_eq!(s.name.to_string(), "umbrella.pose_t");
        assert_eq!(s.doc.as_deref(), Some("A pose."));
        assert_eq!(s.constants.len(), 3);
        assert_eq!(s.constants[1].value_text, "-2");
        assert_eq!(s.constants[2].value_text, "3.14e0");
        let names: Vec<_> = s.members.iter().map(|m| m.name.as_str()).collect();
        assert_eq!(names, ["utime", "xyz", "n", "m", "k", "t", "i"]);
        assert_eq!(s.members[0].doc.as_deref(), Some("when\nmicroseconds"));
        assert_eq!(s.members[1].doc, None);
        assert_eq!(s.members[3].dims.len(), 2);
        assert_eq!(s.members[3].dims[0], Dim::Var("n".into()));
        assert!(matches!(&s.members[5].ty, MemberType::Struct(t) if t.package == "other"));
        assert!(matches!(&s.members[6].ty, MemberType::Struct(t) if t.package == "umbrella"));
    }

    #[test]
    fn errors_name_line_and_column() {
        let e = parse_file("struct a_t {\n  int32_t x\n}", "f.lcm").unwrap_err();
        assert_eq!((e.line, e.col), (3, 1), "{e}");
        assert!(e.to_string().starts_with("f.lcm:3:1: expected `;`"));
        assert!(parse_file("struct a_t { int32_t v[-1]; }", "f").is_err());
        assert!(parse_file("struct a_t { int32_t x; ", "f").is_err());
        assert!(parse_file("enum e { A=1 }", "f").is_err());
        assert!(parse_file("struct a_t { /* never closed", "f").is_err());
        assert!(parse_file("struct a_t { int32_t x$; }", "f").is_err());
    }
}
