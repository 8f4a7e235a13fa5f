//! ROS 1 message specifications: parsing `.msg`/`.srv` text, md5sums and full definitions.
//!
//! This follows genmsg (the reference implementation used by genpy, roscpp and rosbag):
//!
//! * a line's comment (`#` onward) and surrounding whitespace are dropped; empty lines are ignored;
//! * a line containing `=` is a constant `type NAME=value` (for `string` constants the value is the
//!   raw rest of the line, comments included), any other line a field `type name`;
//! * the md5 text lists the constants first (`type NAME=value`), then the fields in order, builtin
//!   fields as written (`float64[36] covariance`) and nested message fields as `<md5 of nested> name`
//!   (array suffixes dropped); lines are joined with `\n`; the md5sum is the MD5 of that text;
//! * a service md5sum is the MD5 of the request md5 text followed directly by the response md5 text;
//! * the full definition (what rosbag stores as `message_definition` and TCPROS sends) is the message
//!   text, then for each dependency (depth-first, in field order, each type once) a line of 80 `=`,
//!   `MSG: pkg/Type` and that type's text.
//!
//! This module only depends on `std`, `md-5` and `thiserror`: the build script includes it to
//! compute the constants of the embedded message types at build time.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use md5::{Digest, Md5};

/// Builtin (primitive) ROS 1 field types; `char` and `byte` are the deprecated aliases of `uint8`
/// and `int8`.
pub const BUILTIN_TYPES: &[&str] = &[
    "bool", "int8", "uint8", "int16", "uint16", "int32", "uint32", "int64", "uint64", "float32",
    "float64", "string", "time", "duration", "char", "byte",
];

/// The separator line genmsg puts between the definitions of a full message definition.
pub const DEFINITION_SEPARATOR: &str =
    "================================================================================";

/// Whether `base` (a type without array suffix) is a builtin ROS 1 type.
pub fn is_builtin(base: &str) -> bool {
    BUILTIN_TYPES.contains(&base)
}

/// Errors found while parsing message definitions or resolving their dependencies.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum MsgSpecError {
    /// A line is neither a valid field nor a valid constant.
    #[error("{type_name}, line {line}: {reason}: {text:?}")]
    InvalidLine {
        /// Message type being parsed (`pkg/Type`).
        type_name: String,
        /// 1-based line number in the definition text.
        line: usize,
        /// The offending line.
        text: String,
        /// What is wrong with it.
        reason: &'static str,
    },
    /// A type name is not of the form `pkg/Type`.
    #[error("invalid message type name {0:?} (expected \"package/Type\")")]
    InvalidTypeName(String),
    /// A message refers to a type that is not registered.
    #[error("{type_name}: depends on unknown message type {missing}")]
    UnknownType {
        /// The type whose field refers to the unknown type.
        type_name: String,
        /// The missing type.
        missing: String,
    },
    /// The requested type is not registered.
    #[error("message type {0} is not registered")]
    NotRegistered(String),
    /// Message types refer to each other in a cycle.
    #[error("message type {0} depends on itself")]
    Cycle(String),
    /// A service definition has no `---` separator line.
    #[error("service {0}: no \"---\" line separating request and response")]
    MissingServiceSeparator(String),
    /// A full (concatenated) definition could not be split into its parts.
    #[error("full definition of {type_name}: {reason}")]
    InvalidFullDefinition {
        /// Top-level type of the definition.
        type_name: String,
        /// What is wrong with it.
        reason: String,
    },
}

/// The array shape of a field.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ArrayLen {
    /// A single value.
    Scalar,
    /// `type[]`: a u32 length prefix then the elements.
    Unbounded,
    /// `type[N]`: exactly N elements, no length prefix.
    Fixed(usize),
}

/// One field of a message.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FieldSpec {
    /// The field type as genmsg records it: builtins as written (`float64[36]`), message types
    /// resolved to `pkg/Type` (with the array suffix kept), `Header` as `std_msgs/Header`.
    pub type_text: String,
    /// The element type without array suffix (`float64`, `geometry_msgs/Point`).
    pub base_type: String,
    /// Array shape.
    pub array: ArrayLen,
    /// Field name.
    pub name: String,
}

impl FieldSpec {
    /// Whether the element type is builtin.
    pub fn is_builtin(&self) -> bool {
        is_builtin(&self.base_type)
    }
}

/// One constant of a message.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ConstantSpec {
    /// Constant type (a builtin other than `time`/`duration`).
    pub type_name: String,
    /// Constant name.
    pub name: String,
    /// The value as written (stripped), as used in the md5 text.
    pub value_text: String,
}

/// A parsed `.msg` definition.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MsgSpec {
    /// `pkg/Type`.
    pub full_name: String,
    /// The original text, verbatim (it is what full definitions contain).
    pub text: String,
    /// Constants in order of appearance.
    pub constants: Vec<ConstantSpec>,
    /// Fields in order of appearance.
    pub fields: Vec<FieldSpec>,
}

impl MsgSpec {
    /// Parse the text of `package/name`.
    pub fn parse(package: &str, name: &str, text: &str) -> Result<Self, MsgSpecError> {
        let full_name = format!("{package}/{name}");
        let mut constants = Vec::new();
        let mut fields = Vec::new();
        for (i, line) in text.split('\n').enumerate() {
            let invalid = |reason| MsgSpecError::InvalidLine {
                type_name: full_name.clone(),
                line: i + 1,
                text: line.to_string(),
                reason,
            };
            let clean = strip_comment(line);
            if clean.is_empty() {
                continue;
            }
            if clean.contains('=') {
                constants.push(parse_constant(line, clean).map_err(invalid)?);
            } else {
                fields.push(parse_field(clean, package).map_err(invalid)?);
            }
        }
        Ok(Self {
            full_name,
            text: text.to_string(),
            constants,
            fields,
        })
    }

    /// The package part of the full name.
    pub fn package(&self) -> &str {
        self.full_name.split('/').next().unwrap_or("")
    }

    /// Message types this one refers to directly, in field order, each once.
    pub fn direct_dependencies(&self) -> Vec<&str> {
        let mut deps: Vec<&str> = Vec::new();
        for f in &self.fields {
            if !f.is_builtin() && !deps.contains(&f.base_type.as_str()) {
                deps.push(&f.base_type);
            }
        }
        deps
    }
}

/// A parsed `.srv` definition: request and response as message specs
/// (`pkg/NameRequest`, `pkg/NameResponse`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SrvSpec {
    /// `pkg/Name`.
    pub full_name: String,
    /// Request part.
    pub request: MsgSpec,
    /// Response part.
    pub response: MsgSpec,
}

impl SrvSpec {
    /// Parse the text of service `package/name`.
    pub fn parse(package: &str, name: &str, text: &str) -> Result<Self, MsgSpecError> {
        let full_name = format!("{package}/{name}");
        // genmsg: comments are stripped line by line, and the first line starting with `---`
        // switches from request to response.
        let mut request = String::new();
        let mut response = String::new();
        let mut in_response = false;
        for line in text.split('\n') {
            let clean = strip_comment(line);
            if !in_response && clean.starts_with("---") {
                in_response = true;
                continue;
            }
            let part = if in_response {
                &mut response
            } else {
                &mut request
            };
            part.push_str(clean);
            part.push('\n');
        }
        if !in_response {
            return Err(MsgSpecError::MissingServiceSeparator(full_name));
        }
        Ok(Self {
            request: MsgSpec::parse(package, &format!("{name}Request"), &request)?,
            response: MsgSpec::parse(package, &format!("{name}Response"), &response)?,
            full_name,
        })
    }
}

fn strip_comment(line: &str) -> &str {
    line.split('#').next().unwrap_or("").trim()
}

fn valid_name(name: &str) -> bool {
    let mut chars = name.chars();
    matches!(chars.next(), Some(c) if c.is_ascii_alphabetic())
        && chars.all(|c| c.is_ascii_alphanumeric() || c == '_')
}

fn valid_type_name(name: &str) -> bool {
    let parts: Vec<&str> = name.split('/').collect();
    match parts.as_slice() {
        [base] => valid_name(base),
        [pkg, base] => valid_name(pkg) && valid_name(base),
        _ => false,
    }
}

/// Split `type[N]` into (`type`, shape).
fn split_array(type_text: &str) -> Result<(&str, ArrayLen), &'static str> {
    match type_text.find('[') {
        None => Ok((type_text, ArrayLen::Scalar)),
        Some(open) => {
            let inner = type_text[open + 1..]
                .strip_suffix(']')
                .ok_or("malformed array type")?;
            let shape = if inner.is_empty() {
                ArrayLen::Unbounded
            } else {
                ArrayLen::Fixed(inner.parse().map_err(|_| "malformed array length")?)
            };
            Ok((&type_text[..open], shape))
        }
    }
}

fn parse_field(clean: &str, package: &str) -> Result<FieldSpec, &'static str> {
    let parts: Vec<&str> = clean.split_whitespace().collect();
    let [ty, name] = parts.as_slice() else {
        return Err("expected \"type name\"");
    };
    if !valid_name(name) {
        return Err("invalid field name");
    }
    let (base, array) = split_array(ty)?;
    if !valid_type_name(base) {
        return Err("invalid field type");
    }
    let resolved = if base == "Header" {
        "std_msgs/Header".to_string()
    } else if is_builtin(base) || base.contains('/') {
        base.to_string()
    } else {
        format!("{package}/{base}")
    };
    let type_text = format!("{resolved}{}", &ty[base.len()..]);
    Ok(FieldSpec {
        type_text,
        base_type: resolved,
        array,
        name: name.to_string(),
    })
}

fn parse_constant(line: &str, clean: &str) -> Result<ConstantSpec, &'static str> {
    let ty = clean
        .split_whitespace()
        .next()
        .ok_or("expected \"type NAME=value\"")?;
    if !is_builtin(ty) || ty == "time" || ty == "duration" {
        return Err("invalid constant type");
    }
    let (name, value) = if ty == "string" {
        // strings take the raw rest of the line after '=' (comments are part of the value)
        let eq = line.find('=').ok_or("expected '='")?;
        let after_type = line.trim_start()[ty.len()..].trim_start();
        let name_end = after_type.find('=').ok_or("expected '='")?;
        (after_type[..name_end].trim(), line[eq + 1..].trim())
    } else {
        let rest = clean[ty.len()..].trim();
        let mut it = rest.splitn(2, '=');
        let name = it.next().unwrap_or("").trim();
        let value = it.next().ok_or("expected '='")?.trim();
        if value.contains('=') {
            return Err("more than one '=' in constant");
        }
        (name, value)
    };
    if !valid_name(name) {
        return Err("invalid constant name");
    }
    if value.is_empty() && ty != "string" {
        return Err("constant has no value");
    }
    Ok(ConstantSpec {
        type_name: ty.to_string(),
        name: name.to_string(),
        value_text: value.to_string(),
    })
}

/// Lowercase hex of a digest.
pub fn hex(bytes: &[u8]) -> String {
    let mut s = String::with_capacity(bytes.len() * 2);
    for b in bytes {
        let _ = write!(s, "{b:02x}");
    }
    s
}

/// MD5 of `text`, as 32 lowercase hex digits.
pub fn md5_hex(text: &str) -> String {
    hex(&Md5::digest(text.as_bytes()))
}

/// A set of message and service specifications that refer to each other.
#[derive(Debug, Clone, Default)]
pub struct MsgRegistry {
    msgs: BTreeMap<String, MsgSpec>,
    srvs: BTreeMap<String, SrvSpec>,
}

impl MsgRegistry {
    /// An empty registry.
    pub fn new() -> Self {
        Self::default()
    }

    /// Parse and register message `package/name`; replaces an earlier one of the same name.
    pub fn add_msg(
        &mut self,
        package: &str,
        name: &str,
        text: &str,
    ) -> Result<&MsgSpec, MsgSpecError> {
        let spec = MsgSpec::parse(package, name, text)?;
        let key = spec.full_name.clone();
        self.msgs.insert(key.clone(), spec);
        Ok(&self.msgs[&key])
    }

    /// Parse and register service `package/name` (its request and response become messages
    /// `package/nameRequest` and `package/nameResponse` too, as in genmsg).
    pub fn add_srv(
        &mut self,
        package: &str,
        name: &str,
        text: &str,
    ) -> Result<&SrvSpec, MsgSpecError> {
        let spec = SrvSpec::parse(package, name, text)?;
        let key = spec.full_name.clone();
        self.msgs
            .insert(spec.request.full_name.clone(), spec.request.clone());
        self.msgs
            .insert(spec.response.full_name.clone(), spec.response.clone());
        self.srvs.insert(key.clone(), spec);
        Ok(&self.srvs[&key])
    }

    /// Register every part of a full definition (as stored in a bag's `message_definition` or sent
    /// in a TCPROS header) of type `type_name`.
    pub fn add_full_definition(
        &mut self,
        type_name: &str,
        definition: &str,
    ) -> Result<(), MsgSpecError> {
        let bad = |reason: String| MsgSpecError::InvalidFullDefinition {
            type_name: type_name.to_string(),
            reason,
        };
        let mut current = type_name.to_string();
        let mut text = String::new();
        let mut parts = Vec::new();
        let mut lines = definition.split('\n').peekable();
        while let Some(line) = lines.next() {
            if line.trim_end() == DEFINITION_SEPARATOR {
                let header = lines
                    .next()
                    .ok_or_else(|| bad("separator at the end".into()))?;
                let dep = header
                    .trim()
                    .strip_prefix("MSG:")
                    .ok_or_else(|| bad(format!("expected \"MSG: pkg/Type\", got {header:?}")))?
                    .trim();
                parts.push((std::mem::replace(&mut current, dep.to_string()), text));
                text = String::new();
                continue;
            }
            text.push_str(line);
            text.push('\n');
        }
        parts.push((current, text));
        for (name, text) in parts {
            let (pkg, base) = split_type_name(&name)?;
            self.add_msg(pkg, base, &text)?;
        }
        Ok(())
    }

    /// The specification of message `full_name` (`pkg/Type`; `Header` means `std_msgs/Header`).
    pub fn get(&self, full_name: &str) -> Option<&MsgSpec> {
        self.msgs.get(normalize(full_name))
    }

    /// The specification of service `full_name`.
    pub fn get_srv(&self, full_name: &str) -> Option<&SrvSpec> {
        self.srvs.get(full_name)
    }

    /// Registered message type names, sorted.
    pub fn msg_names(&self) -> impl Iterator<Item = &str> {
        self.msgs.keys().map(String::as_str)
    }

    /// Registered service type names, sorted.
    pub fn srv_names(&self) -> impl Iterator<Item = &str> {
        self.srvs.keys().map(String::as_str)
    }

    fn lookup(&self, full_name: &str) -> Result<&MsgSpec, MsgSpecError> {
        self.get(full_name)
            .ok_or_else(|| MsgSpecError::NotRegistered(full_name.to_string()))
    }

    /// The text genmsg hashes for the md5sum of `full_name`.
    pub fn md5_text(&self, full_name: &str) -> Result<String, MsgSpecError> {
        self.md5_text_of(
            self.lookup(full_name)?,
            &mut Vec::new(),
            &mut BTreeMap::new(),
        )
    }

    /// md5 text of `spec`; `path` holds the types being expanded (cycle detection), `memo` the
    /// md5sums already computed (shared dependencies are hashed once).
    fn md5_text_of(
        &self,
        spec: &MsgSpec,
        path: &mut Vec<String>,
        memo: &mut BTreeMap<String, String>,
    ) -> Result<String, MsgSpecError> {
        if path.contains(&spec.full_name) {
            return Err(MsgSpecError::Cycle(spec.full_name.clone()));
        }
        path.push(spec.full_name.clone());
        let mut buf = String::new();
        for c in &spec.constants {
            let _ = writeln!(buf, "{} {}={}", c.type_name, c.name, c.value_text);
        }
        for f in &spec.fields {
            if f.is_builtin() {
                let _ = writeln!(buf, "{} {}", f.type_text, f.name);
                continue;
            }
            let sub_md5 = match memo.get(&f.base_type) {
                Some(m) => m.clone(),
                None => {
                    let sub = self
                        .get(&f.base_type)
                        .ok_or_else(|| MsgSpecError::UnknownType {
                            type_name: spec.full_name.clone(),
                            missing: f.base_type.clone(),
                        })?;
                    let m = md5_hex(&self.md5_text_of(sub, path, memo)?);
                    memo.insert(f.base_type.clone(), m.clone());
                    m
                }
            };
            let _ = writeln!(buf, "{sub_md5} {}", f.name);
        }
        path.pop();
        Ok(buf.trim().to_string())
    }

    /// The md5sum of message `full_name`, as 32 lowercase hex digits.
    pub fn md5(&self, full_name: &str) -> Result<String, MsgSpecError> {
        Ok(md5_hex(&self.md5_text(full_name)?))
    }

    /// The md5sum of service `full_name`.
    pub fn srv_md5(&self, full_name: &str) -> Result<String, MsgSpecError> {
        let srv = self
            .srvs
            .get(full_name)
            .ok_or_else(|| MsgSpecError::NotRegistered(full_name.to_string()))?;
        let mut memo = BTreeMap::new();
        let mut text = self.md5_text_of(&srv.request, &mut Vec::new(), &mut memo)?;
        text.push_str(&self.md5_text_of(&srv.response, &mut Vec::new(), &mut memo)?);
        Ok(md5_hex(&text))
    }

    /// All message types `full_name` depends on: depth-first, in field order, each once.
    pub fn dependencies(&self, full_name: &str) -> Result<Vec<String>, MsgSpecError> {
        let spec = self.lookup(full_name)?;
        let mut out = Vec::new();
        self.collect_deps(spec, &mut vec![spec.full_name.clone()], &mut out)?;
        Ok(out)
    }

    /// Depth-first pre-order walk. A type already in `out` had its whole subtree added when it
    /// was first met, so skipping it keeps genmsg's order (first occurrence) in linear time.
    fn collect_deps(
        &self,
        spec: &MsgSpec,
        path: &mut Vec<String>,
        out: &mut Vec<String>,
    ) -> Result<(), MsgSpecError> {
        for dep in spec.direct_dependencies() {
            if path.iter().any(|p| p == dep) {
                return Err(MsgSpecError::Cycle(dep.to_string()));
            }
            if out.iter().any(|d| d == dep) {
                continue;
            }
            let sub = self.get(dep).ok_or_else(|| MsgSpecError::UnknownType {
                type_name: spec.full_name.clone(),
                missing: dep.to_string(),
            })?;
            out.push(dep.to_string());
            path.push(dep.to_string());
            self.collect_deps(sub, path, out)?;
            path.pop();
        }
        Ok(())
    }

    /// The full definition of `full_name` exactly as genpy/rospy and rosbag produce it.
    pub fn full_definition(&self, full_name: &str) -> Result<String, MsgSpecError> {
        let spec = self.lookup(full_name)?;
        let mut buf = String::new();
        buf.push_str(&spec.text);
        buf.push('\n');
        for dep in self.dependencies(full_name)? {
            buf.push_str(DEFINITION_SEPARATOR);
            buf.push('\n');
            let _ = writeln!(buf, "MSG: {dep}");
            buf.push_str(&self.lookup(&dep)?.text);
            buf.push('\n');
        }
        buf.pop();
        Ok(buf)
    }
}

fn normalize(name: &str) -> &str {
    if name == "Header" {
        "std_msgs/Header"
    } else {
        name
    }
}

/// Split `pkg/Type` into its parts.
pub fn split_type_name(name: &str) -> Result<(&str, &str), MsgSpecError> {
    let name = normalize(name);
    match name.split_once('/') {
        Some((pkg, base)) if valid_name(pkg) && valid_name(base) => Ok((pkg, base)),
        _ => Err(MsgSpecError::InvalidTypeName(name.to_string())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_constants_fields_and_arrays() {
        let spec = MsgSpec::parse(
            "p",
            "T",
            "# c\nuint8 A=1 # one\nstring S=a # b\nHeader header\nPoint[] pts\nfloat64[36] cov\n",
        )
        .unwrap();
        assert_eq!(spec.constants[0].value_text, "1");
        assert_eq!(spec.constants[1].value_text, "a # b");
        assert_eq!(spec.fields[0].base_type, "std_msgs/Header");
        assert_eq!(spec.fields[1].type_text, "p/Point[]");
        assert_eq!(spec.fields[1].array, ArrayLen::Unbounded);
        assert_eq!(spec.fields[2].array, ArrayLen::Fixed(36));
        assert_eq!(
            spec.direct_dependencies(),
            vec!["std_msgs/Header", "p/Point"]
        );
    }

    #[test]
    fn rejects_bad_lines() {
        assert!(MsgSpec::parse("p", "T", "float64 x y\n").is_err());
        assert!(MsgSpec::parse("p", "T", "time T=3\n").is_err());
        assert!(MsgSpec::parse("p", "T", "float64[x] a\n").is_err());
        assert!(MsgSpec::parse("p", "T", "float64 1a\n").is_err());
    }

    #[test]
    fn point_md5_is_the_well_known_one() {
        let mut r = MsgRegistry::new();
        r.add_msg(
            "geometry_msgs",
            "Point",
            "float64 x\nfloat64 y\nfloat64 z\n",
        )
        .unwrap();
        assert_eq!(
            r.md5("geometry_msgs/Point").unwrap(),
            "4a842b65f413084dc2b10fb484ea7f17"
        );
    }

    #[test]
    fn unknown_dependency_is_reported() {
        let mut r = MsgRegistry::new();
        r.add_msg("p", "T", "Q q\n").unwrap();
        let err = r.md5("p/T").unwrap_err();
        assert!(err.to_string().contains("p/Q"), "{err}");
    }

    #[test]
    fn cycles_are_errors_not_stack_overflows() {
        let mut r = MsgRegistry::new();
        r.add_msg("p", "A", "B b\n").unwrap();
        r.add_msg("p", "B", "A a\n").unwrap();
        assert!(matches!(r.md5("p/A"), Err(MsgSpecError::Cycle(_))));
        assert!(matches!(r.dependencies("p/A"), Err(MsgSpecError::Cycle(_))));
    }
}
