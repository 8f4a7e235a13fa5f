//! XML-RPC values, calls and responses, as the ROS 1 master and slave APIs use them.
//!
//! A small, bounded parser (no DTDs, no external entities, nesting and size limits) and an
//! encoder. Untyped `<value>text</value>` is a string, as the XML-RPC spec says.

use std::fmt::Write as _;

/// Deepest nesting of values accepted.
pub const MAX_DEPTH: usize = 32;

/// An XML-RPC value.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    /// `<int>` / `<i4>`.
    Int(i32),
    /// `<boolean>`.
    Bool(bool),
    /// `<string>` or untyped text.
    Str(String),
    /// `<double>`.
    Double(f64),
    /// `<array>`.
    Array(Vec<Value>),
    /// `<struct>`: members in document order.
    Struct(Vec<(String, Value)>),
    /// `<base64>`, kept as its text.
    Base64(String),
    /// `<nil/>` (an extension some peers send).
    Nil,
}

impl Value {
    /// The integer, if this is one.
    pub fn as_int(&self) -> Option<i32> {
        match self {
            Value::Int(i) => Some(*i),
            _ => None,
        }
    }
    /// The string, if this is one.
    pub fn as_str(&self) -> Option<&str> {
        match self {
            Value::Str(s) => Some(s),
            _ => None,
        }
    }
    /// The elements, if this is an array.
    pub fn as_array(&self) -> Option<&[Value]> {
        match self {
            Value::Array(a) => Some(a),
            _ => None,
        }
    }
    /// A number as f64 (ints and doubles).
    pub fn as_f64(&self) -> Option<f64> {
        match self {
            Value::Int(i) => Some(*i as f64),
            Value::Double(d) => Some(*d),
            _ => None,
        }
    }
    /// A short description for error messages.
    pub fn describe(&self) -> String {
        let s = match self {
            Value::Int(i) => format!("int {i}"),
            Value::Bool(b) => format!("boolean {b}"),
            Value::Str(s) => format!("string {s:?}"),
            Value::Double(d) => format!("double {d}"),
            Value::Array(a) => format!("array of {}", a.len()),
            Value::Struct(m) => format!("struct of {}", m.len()),
            Value::Base64(_) => "base64".into(),
            Value::Nil => "nil".into(),
        };
        if s.chars().count() > 80 {
            format!("{}…", s.chars().take(80).collect::<String>())
        } else {
            s
        }
    }
}

impl From<&str> for Value {
    fn from(s: &str) -> Value {
        Value::Str(s.to_string())
    }
}
impl From<String> for Value {
    fn from(s: String) -> Value {
        Value::Str(s)
    }
}
impl From<i32> for Value {
    fn from(i: i32) -> Value {
        Value::Int(i)
    }
}

/// Malformed XML-RPC.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum XmlRpcError {
    /// Not well-formed, or not the expected structure.
    #[error("malformed XML-RPC at byte {offset}: {message}")]
    Malformed {
        /// Byte offset in the document.
        offset: usize,
        /// What is wrong.
        message: String,
    },
    /// A `<fault>` response.
    #[error("XML-RPC fault {code}: {message}")]
    Fault {
        /// faultCode.
        code: i32,
        /// faultString.
        message: String,
    },
}

fn escape(s: &str, out: &mut String) {
    for c in s.chars() {
        match c {
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '&' => out.push_str("&amp;"),
            '"' => out.push_str("&quot;"),
            '\r' => out.push_str("&#13;"),
            c => out.push(c),
        }
    }
}

fn encode_value(v: &Value, out: &mut String) {
    out.push_str("<value>");
    match v {
        Value::Int(i) => {
            let _ = write!(out, "<i4>{i}</i4>");
        }
        Value::Bool(b) => {
            let _ = write!(out, "<boolean>{}</boolean>", u8::from(*b));
        }
        Value::Str(s) => {
            out.push_str("<string>");
            escape(s, out);
            out.push_str("</string>");
        }
        Value::Double(d) => {
            let d = if d.is_finite() { *d } else { 0.0 };
            let _ = write!(out, "<double>{d:?}</double>");
        }
        Value::Array(a) => {
            out.push_str("<array><data>");
            for e in a {
                encode_value(e, out);
            }
            out.push_str("</data></array>");
        }
        Value::Struct(m) => {
            out.push_str("<struct>");
            for (k, e) in m {
                out.push_str("<member><name>");
                escape(k, out);
                out.push_str("</name>");
                encode_value(e, out);
                out.push_str("</member>");
            }
            out.push_str("</struct>");
        }
        Value::Base64(b) => {
            out.push_str("<base64>");
            escape(b, out);
            out.push_str("</base64>");
        }
        Value::Nil => out.push_str("<nil/>"),
    }
    out.push_str("</value>");
}

/// A `<methodCall>` document.
pub fn method_call(method: &str, params: &[Value]) -> String {
    let mut out = String::from("<?xml version=\"1.0\"?>\n<methodCall><methodName>");
    escape(method, &mut out);
    out.push_str("</methodName><params>");
    for p in params {
        out.push_str("<param>");
        encode_value(p, &mut out);
        out.push_str("</param>");
    }
    out.push_str("</params></methodCall>\n");
    out
}

/// A `<methodResponse>` document with one value.
pub fn method_response(v: &Value) -> String {
    let mut out = String::from("<?xml version=\"1.0\"?>\n<methodResponse><params><param>");
    encode_value(v, &mut out);
    out.push_str("</param></params></methodResponse>\n");
    out
}

/// A `<fault>` response.
pub fn fault_response(code: i32, message: &str) -> String {
    let mut out = String::from("<?xml version=\"1.0\"?>\n<methodResponse><fault>");
    encode_value(
        &Value::Struct(vec![
            ("faultCode".into(), Value::Int(code)),
            ("faultString".into(), Value::Str(message.into())),
        ]),
        &mut out,
    );
    out.push_str("</fault></methodResponse>\n");
    out
}

#[derive(Debug, Clone, PartialEq)]
enum Tok {
    Open(String),
    Close(String),
    Empty(String),
    Text(String),
}

struct Lexer<'a> {
    s: &'a str,
    pos: usize,
}

impl<'a> Lexer<'a> {
    fn err<T>(&self, message: impl Into<String>) -> Result<T, XmlRpcError> {
        Err(XmlRpcError::Malformed {
            offset: self.pos,
            message: message.into(),
        })
    }

    fn unescape(&self, raw: &str) -> Result<String, XmlRpcError> {
        let mut out = String::with_capacity(raw.len());
        let mut rest = raw;
        while let Some(i) = rest.find('&') {
            out.push_str(&rest[..i]);
            rest = &rest[i..];
            let Some(end) = rest.find(';') else {
                return self.err("unterminated entity");
            };
            let ent = &rest[1..end];
            match ent {
                "lt" => out.push('<'),
                "gt" => out.push('>'),
                "amp" => out.push('&'),
                "quot" => out.push('"'),
                "apos" => out.push('\''),
                _ => {
                    let code = if let Some(h) = ent.strip_prefix("#x") {
                        u32::from_str_radix(h, 16).ok()
                    } else if let Some(d) = ent.strip_prefix('#') {
                        d.parse().ok()
                    } else {
                        None
                    };
                    match code.and_then(char::from_u32) {
                        Some(c) => out.push(c),
                        None => return self.err(format!("unknown entity &{ent};")),
                    }
                }
            }
            rest = &rest[end + 1..];
        }
        out.push_str(rest);
        Ok(out)
    }

    /// The next token, skipping the XML declaration, comments and whitespace-only text.
    fn next(&mut self) -> Result<Option<Tok>, XmlRpcError> {
        loop {
            let rest = &self.s[self.pos..];
            if rest.is_empty() {
                return Ok(None);
            }
            if let Some(r) = rest.strip_prefix('<') {
                if r.starts_with('?') {
                    let Some(e) = rest.find("?>") else {
                        return self.err("unterminated <?");
                    };
                    self.pos += e + 2;
                    continue;
                }
                if r.starts_with("!--") {
                    let Some(e) = rest.find("-->") else {
                        return self.err("unterminated comment");
                    };
                    self.pos += e + 3;
                    continue;
                }
                if r.starts_with('!') {
                    return self.err("DTDs and CDATA are not accepted");
                }
                let Some(e) = rest.find('>') else {
                    return self.err("unterminated tag");
                };
                let inner = &rest[1..e];
                self.pos += e + 1;
                let (inner, close, empty) = if let Some(n) = inner.strip_prefix('/') {
                    (n, true, false)
                } else if let Some(n) = inner.strip_suffix('/') {
                    (n, false, true)
                } else {
                    (inner, false, false)
                };
                // Attributes are not used by XML-RPC; keep the element name only.
                let name = inner.split_whitespace().next().unwrap_or("").to_string();
                if name.is_empty() {
                    return self.err("empty tag name");
                }
                return Ok(Some(if close {
                    Tok::Close(name)
                } else if empty {
                    Tok::Empty(name)
                } else {
                    Tok::Open(name)
                }));
            }
            let e = rest.find('<').unwrap_or(rest.len());
            let raw = &rest[..e];
            self.pos += e;
            return Ok(Some(Tok::Text(self.unescape(raw)?)));
        }
    }
}

struct Parser<'a> {
    lex: Lexer<'a>,
    peeked: Option<Tok>,
}

impl<'a> Parser<'a> {
    fn new(s: &'a str) -> Self {
        Parser {
            lex: Lexer { s, pos: 0 },
            peeked: None,
        }
    }

    fn err<T>(&self, message: impl Into<String>) -> Result<T, XmlRpcError> {
        self.lex.err(message)
    }

    fn peek_raw(&mut self) -> Result<Option<&Tok>, XmlRpcError> {
        if self.peeked.is_none() {
            self.peeked = self.lex.next()?;
        }
        Ok(self.peeked.as_ref())
    }

    fn raw(&mut self) -> Result<Option<Tok>, XmlRpcError> {
        match self.peeked.take() {
            Some(t) => Ok(Some(t)),
            None => self.lex.next(),
        }
    }

    /// Next token that is not whitespace-only text.
    fn tok(&mut self) -> Result<Tok, XmlRpcError> {
        loop {
            match self.raw()? {
                Some(Tok::Text(t)) if t.trim().is_empty() => continue,
                Some(t) => return Ok(t),
                None => return self.err("unexpected end of document"),
            }
        }
    }

    fn peek(&mut self) -> Result<Option<Tok>, XmlRpcError> {
        loop {
            match self.peek_raw()? {
                Some(Tok::Text(t)) if t.trim().is_empty() => {
                    self.peeked = None;
                }
                other => return Ok(other.cloned()),
            }
        }
    }

    fn open(&mut self, name: &str) -> Result<(), XmlRpcError> {
        match self.tok()? {
            Tok::Open(n) if n == name => Ok(()),
            t => self.err(format!("expected <{name}>, found {t:?}")),
        }
    }

    fn close(&mut self, name: &str) -> Result<(), XmlRpcError> {
        match self.tok()? {
            Tok::Close(n) if n == name => Ok(()),
            t => self.err(format!("expected </{name}>, found {t:?}")),
        }
    }

    /// Text up to `</name>` (possibly empty).
    fn text_until(&mut self, name: &str) -> Result<String, XmlRpcError> {
        let mut s = String::new();
        loop {
            match self.raw()? {
                Some(Tok::Text(t)) => s.push_str(&t),
                Some(Tok::Close(n)) if n == name => return Ok(s),
                Some(t) => return self.err(format!("expected text in <{name}>, found {t:?}")),
                None => return self.err("unexpected end of document"),
            }
        }
    }

    /// After `<value>` was consumed.
    fn value_body(&mut self, depth: usize) -> Result<Value, XmlRpcError> {
        if depth > MAX_DEPTH {
            return self.err(format!("values nested deeper than {MAX_DEPTH}"));
        }
        // Untyped text, or a typed child.
        let mut text = String::new();
        loop {
            match self.raw()? {
                Some(Tok::Text(t)) => text.push_str(&t),
                Some(Tok::Close(n)) if n == "value" => return Ok(Value::Str(text)),
                Some(Tok::Empty(n)) => {
                    let v = match n.as_str() {
                        "nil" => Value::Nil,
                        "string" => Value::Str(String::new()),
                        _ => return self.err(format!("unexpected <{n}/>")),
                    };
                    self.close("value")?;
                    return Ok(v);
                }
                Some(Tok::Open(n)) => {
                    if !text.trim().is_empty() {
                        return self.err("text mixed with a typed value");
                    }
                    let v = self.typed(&n, depth)?;
                    self.close("value")?;
                    return Ok(v);
                }
                Some(t) => return self.err(format!("unexpected {t:?} in <value>")),
                None => return self.err("unexpected end of document"),
            }
        }
    }

    fn typed(&mut self, n: &str, depth: usize) -> Result<Value, XmlRpcError> {
        Ok(match n {
            "i4" | "int" => {
                let t = self.text_until(n)?;
                match t.trim().parse::<i32>() {
                    Ok(i) => Value::Int(i),
                    Err(_) => return self.err(format!("bad integer {t:?}")),
                }
            }
            "boolean" => match self.text_until(n)?.trim() {
                "1" | "true" => Value::Bool(true),
                "0" | "false" => Value::Bool(false),
                t => return self.err(format!("bad boolean {t:?}")),
            },
            "double" => {
                let t = self.text_until(n)?;
                match t.trim().parse::<f64>() {
                    Ok(d) => Value::Double(d),
                    Err(_) => return self.err(format!("bad double {t:?}")),
                }
            }
            "string" => Value::Str(self.text_until(n)?),
            "base64" => Value::Base64(self.text_until(n)?.trim().to_string()),
            "array" => {
                let mut items = Vec::new();
                match self.tok()? {
                    Tok::Empty(d) if d == "data" => {}
                    Tok::Open(d) if d == "data" => loop {
                        match self.tok()? {
                            Tok::Open(v) if v == "value" => {
                                items.push(self.value_body(depth + 1)?);
                            }
                            Tok::Close(d) if d == "data" => break,
                            t => return self.err(format!("unexpected {t:?} in <data>")),
                        }
                    },
                    t => return self.err(format!("expected <data>, found {t:?}")),
                }
                self.close("array")?;
                Value::Array(items)
            }
            "struct" => {
                let mut members = Vec::new();
                loop {
                    match self.tok()? {
                        Tok::Open(m) if m == "member" => {
                            self.open("name")?;
                            let name = self.text_until("name")?;
                            self.open("value")?;
                            let v = self.value_body(depth + 1)?;
                            self.close("member")?;
                            members.push((name, v));
                        }
                        Tok::Close(s) if s == "struct" => break,
                        t => return self.err(format!("unexpected {t:?} in <struct>")),
                    }
                }
                Value::Struct(members)
            }
            "dateTime.iso8601" => Value::Str(self.text_until(n)?),
            other => return self.err(format!("unknown value type <{other}>")),
        })
    }

    fn params(&mut self) -> Result<Vec<Value>, XmlRpcError> {
        let mut out = Vec::new();
        match self.tok()? {
            Tok::Empty(p) if p == "params" => return Ok(out),
            Tok::Open(p) if p == "params" => {}
            t => return self.err(format!("expected <params>, found {t:?}")),
        }
        loop {
            match self.tok()? {
                Tok::Open(p) if p == "param" => {
                    self.open("value")?;
                    out.push(self.value_body(0)?);
                    self.close("param")?;
                }
                Tok::Close(p) if p == "params" => return Ok(out),
                t => return self.err(format!("unexpected {t:?} in <params>")),
            }
        }
    }
}

/// Parses a `<methodCall>`: the method name and its parameters.
pub fn parse_call(xml: &str) -> Result<(String, Vec<Value>), XmlRpcError> {
    let mut p = Parser::new(xml);
    p.open("methodCall")?;
    p.open("methodName")?;
    let name = p.text_until("methodName")?.trim().to_string();
    let params = match p.peek()? {
        Some(Tok::Close(n)) if n == "methodCall" => Vec::new(),
        _ => p.params()?,
    };
    p.close("methodCall")?;
    Ok((name, params))
}

/// Parses a `<methodResponse>`: its value, or the fault as an error.
pub fn parse_response(xml: &str) -> Result<Value, XmlRpcError> {
    let mut p = Parser::new(xml);
    p.open("methodResponse")?;
    match p.peek()? {
        Some(Tok::Open(n)) if n == "fault" => {
            p.tok()?;
            p.open("value")?;
            let v = p.value_body(0)?;
            let (mut code, mut message) = (0, String::new());
            if let Value::Struct(m) = v {
                for (k, v) in m {
                    match (k.as_str(), v) {
                        ("faultCode", Value::Int(c)) => code = c,
                        ("faultString", Value::Str(s)) => message = s,
                        _ => {}
                    }
                }
            }
            Err(XmlRpcError::Fault { code, message })
        }
        _ => {
            let mut params = p.params()?;
            p.close("methodResponse")?;
            if params.len() != 1 {
                return p.err(format!("a response has one value, not {}", params.len()));
            }
            Ok(params.remove(0))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_calls_and_responses() {
        let params = vec![
            Value::from("/umbrella"),
            Value::Int(-3),
            Value::Array(vec![Value::Array(vec!["TCPROS".into()])]),
            Value::Struct(vec![("a<b".into(), Value::Double(1.5))]),
            Value::Bool(true),
            Value::from("x & y <z>"),
        ];
        let (name, back) = parse_call(&method_call("requestTopic", &params)).unwrap();
        assert_eq!(name, "requestTopic");
        assert_eq!(back, params);
        let v = Value::Array(vec![Value::Int(1), "".into(), Value::Array(vec![])]);
        assert_eq!(parse_response(&method_response(&v)).unwrap(), v);
        assert_eq!(
            parse_response(&fault_response(7, "boom")).unwrap_err(),
            XmlRpcError::Fault {
                code: 7,
                message: "boom".into()
            }
        );
    }

    #[test]
    fn base64_text_is_escaped() {
        // Base64 text holding markup (escaped in the input) was written back unescaped.
        let doc = "<methodResponse><params><param><value><base64>a&lt;b&amp;</base64></value>\
                   </param></params></methodResponse>";
        let v = parse_response(doc).unwrap();
        assert_eq!(v, Value::Base64("a<b&".into()));
        assert_eq!(parse_response(&method_response(&v)).unwrap(), v);
    }

    #[test]
    fn accepts_python_style_documents() {
        let doc = "<?xml version='1.0'?>\n<methodResponse>\n<params>\n<param>\n<value><array><data>\n<value><int>1</int></value>\n<value><string></string></value>\n<value>untyped &amp; text</value>\n<value><array><data>\n</data></array></value>\n</data></array></value>\n</param>\n</params>\n</methodResponse>\n";
        let v = parse_response(doc).unwrap();
        assert_eq!(
            v,
            Value::Array(vec![
                Value::Int(1),
                Value::Str(String::new()),
                Value::Str("untyped & text".into()),
                Value::Array(vec![]),
            ])
        );
    }

    #[test]
    fn malformed_documents_are_errors_not_panics() {
        let deep = format!(
            "<methodResponse><params><param>{}</param></params></methodResponse>",
            "<value><array><data>".repeat(100)
        );
        for doc in [
            "",
            "<methodCall>",
            "<methodCall><methodName>x</methodName><params><param><value><i4>zz</i4></value></param></params></methodCall>",
            "<methodResponse><params></params></methodResponse>",
            "<!DOCTYPE x [<!ENTITY a 'b'>]><methodCall/>",
            "<methodCall><methodName>&bogus;</methodName></methodCall>",
            "<methodResponse><params><param><value><struct><member><name>a</name></member></struct></value></param></params></methodResponse>",
            "<<<<>>>>",
            "<methodCall><methodName>é\u{301}</methodName><params><param><value>é",
            deep.as_str(),
        ] {
            assert!(
                parse_call(doc).is_err() || parse_response(doc).is_err(),
                "{doc:?}"
            );
            let _ = parse_response(doc);
        }
    }
}
