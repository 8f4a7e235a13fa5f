//! LCM type-definition (`.lcm`) parser, fingerprint computation and Rust code
//! generator.
//!
//! This module is compiled twice: by `build.rs` (through `#[path]`) to generate
//! `$OUT_DIR/lcm_types.rs`, and by the library's unit tests (`cfg(test)`) so the
//! parser and the hash are tested with `cargo test`. It therefore uses only
//! `std`.
//!
//! Pipeline: [`parse_file`] turns one `.lcm` source into [`Struct`]s,
//! [`Schema::new`] resolves and validates all of them together (type
//! references, array sizes, cycles), [`Schema::fingerprint`] computes the
//! recursive fingerprint exactly as `lcm-gen` does, and [`emit::emit_rust`]
//! writes the Rust module.

pub(crate) mod emit;
pub(crate) mod hash;
pub(crate) mod parse;

pub(crate) use parse::parse_file;

use std::collections::{BTreeMap, HashSet};
use std::fmt;

/// The primitive LCM types, in the spelling `lcm-gen` hashes.
pub(crate) const PRIMITIVES: &[&str] = &[
    "int8_t", "int16_t", "int32_t", "int64_t", "byte", "float", "double", "string", "boolean",
];

/// True for the names `lcm-gen` treats as primitive types.
pub(crate) fn is_primitive(name: &str) -> bool {
    PRIMITIVES.contains(&name)
}

/// True for the primitive types that may size a variable-length array.
pub(crate) fn is_integer(name: &str) -> bool {
    matches!(name, "int8_t" | "int16_t" | "int32_t" | "int64_t")
}

/// A fully qualified LCM type name (`package.name`, package may be empty).
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub(crate) struct TypeName {
    /// Package (`umbrella`), empty when the file declared none.
    pub package: String,
    /// Short name (`dispatch_t`).
    pub name: String,
}

impl fmt::Display for TypeName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.package.is_empty() {
            write!(f, "{}", self.name)
        } else {
            write!(f, "{}.{}", self.package, self.name)
        }
    }
}

/// The type of a member: a primitive or a reference to a struct.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) enum MemberType {
    /// One of [`PRIMITIVES`].
    Primitive(String),
    /// Another struct, by qualified name.
    Struct(TypeName),
}

/// One array dimension.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) enum Dim {
    /// Fixed size; `text` is the size exactly as written (it is hashed).
    Const {
        /// Parsed size.
        size: u64,
        /// Source text of the size.
        text: String,
    },
    /// Sized by an earlier integer member of the same struct.
    Var(String),
}

impl Dim {
    /// The mode `lcm-gen` hashes: 0 for a constant size, 1 for a variable one.
    pub(crate) fn mode(&self) -> i8 {
        match self {
            Dim::Const { .. } => 0,
            Dim::Var(_) => 1,
        }
    }

    /// The size string `lcm-gen` hashes.
    pub(crate) fn size_text(&self) -> &str {
        match self {
            Dim::Const { text, .. } => text,
            Dim::Var(name) => name,
        }
    }
}

/// One data member of a struct.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Member {
    /// Member name as written.
    pub name: String,
    /// Element type.
    pub ty: MemberType,
    /// Dimensions, outermost first.
    pub dims: Vec<Dim>,
    /// Comment text attached in the source, if any.
    pub doc: Option<String>,
    /// Source line (1-based).
    pub line: usize,
}

/// A constant declared in a struct (`const int8_t KIND_GO_TO = 1;`).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Constant {
    /// Constant name.
    pub name: String,
    /// Primitive type (integers, float or double).
    pub ty: String,
    /// Value as written in the source.
    pub value_text: String,
    /// Comment text attached in the source, if any.
    pub doc: Option<String>,
    /// Source line (1-based).
    pub line: usize,
}

/// One parsed struct.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Struct {
    /// Qualified name.
    pub name: TypeName,
    /// Data members in declaration (= wire) order.
    pub members: Vec<Member>,
    /// Constants (not hashed, not on the wire).
    pub constants: Vec<Constant>,
    /// Comment text attached in the source, if any.
    pub doc: Option<String>,
    /// File the struct came from (for messages).
    pub file: String,
    /// Source line of the `struct` keyword.
    pub line: usize,
}

/// A validation error over the set of parsed structs.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct SchemaError {
    /// File of the offending struct.
    pub file: String,
    /// Line of the offending declaration.
    pub line: usize,
    /// What is wrong.
    pub message: String,
}

impl fmt::Display for SchemaError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}:{}: {}", self.file, self.line, self.message)
    }
}

impl std::error::Error for SchemaError {}

/// All structs of a generation run, validated and indexed by name.
#[derive(Debug, Clone)]
pub(crate) struct Schema {
    /// Structs by qualified name (sorted: output is deterministic).
    pub structs: BTreeMap<TypeName, Struct>,
}

impl Schema {
    /// Index and validate `structs`: unique names, resolvable struct
    /// references, array sizes that name an earlier integer member, constant
    /// types and ranges, and no type that contains itself through anything
    /// other than a variable-length array (which would have infinite size).
    pub(crate) fn new(structs: Vec<Struct>) -> Result<Schema, SchemaError> {
        let mut map = BTreeMap::new();
        for s in structs {
            if let Some(prev) = map.get(&s.name) {
                let prev: &Struct = prev;
                return Err(SchemaError {
                    file: s.file.clone(),
                    line: s.line,
                    message: format!(
                        "struct {} already defined at {}:{}",
                        s.name, prev.file, prev.line
                    ),
                });
            }
            map.insert(s.name.clone(), s);
        }
        let schema = Schema { structs: map };
        for s in schema.structs.values() {
            schema.validate_struct(s)?;
        }
        for s in schema.structs.values() {
            schema.check_finite(s)?;
        }
        Ok(schema)
    }

    fn validate_struct(&self, s: &Struct) -> Result<(), SchemaError> {
        let err = |line: usize, message: String| SchemaError {
            file: s.file.clone(),
            line,
            message: format!("in struct {}: {}", s.name, message),
        };
        let mut seen: Vec<&Member> = Vec::new();
        let mut names = HashSet::new();
        for c in &s.constants {
            if !names.insert(c.name.as_str()) {
                return Err(err(c.line, format!("duplicate name `{}`", c.name)));
            }
            check_constant(c).map_err(|m| err(c.line, m))?;
        }
        for m in &s.members {
            if !names.insert(m.name.as_str()) {
                return Err(err(m.line, format!("duplicate name `{}`", m.name)));
            }
            if let MemberType::Struct(t) = &m.ty
                && !self.structs.contains_key(t)
            {
                return Err(err(
                    m.line,
                    format!("member `{}` has unknown type `{}`", m.name, t),
                ));
            }
            for d in &m.dims {
                match d {
                    Dim::Const { size, .. } => {
                        if *size == 0 || *size > i32::MAX as u64 {
                            return Err(err(
                                m.line,
                                format!("member `{}`: array size {} out of range", m.name, size),
                            ));
                        }
                    }
                    Dim::Var(v) => {
                        let Some(sizer) = seen.iter().find(|p| &p.name == v) else {
                            return Err(err(
                                m.line,
                                format!(
                                    "member `{}`: array size `{}` is not an earlier member",
                                    m.name, v
                                ),
                            ));
                        };
                        let ok = sizer.dims.is_empty()
                            && matches!(&sizer.ty, MemberType::Primitive(p) if is_integer(p));
                        if !ok {
                            return Err(err(
                                m.line,
                                format!(
                                    "member `{}`: array size `{}` must be a scalar integer member",
                                    m.name, v
                                ),
                            ));
                        }
                    }
                }
            }
            seen.push(m);
        }
        Ok(())
    }

    /// Reject types that would contain themselves by value (directly, in a
    /// fixed-size array, or through other structs doing so).
    fn check_finite(&self, s: &Struct) -> Result<(), SchemaError> {
        fn walk(schema: &Schema, t: &TypeName, root: &TypeName, stack: &mut Vec<TypeName>) -> bool {
            let Some(s) = schema.structs.get(t) else {
                return true;
            };
            for m in &s.members {
                if m.dims.iter().any(|d| matches!(d, Dim::Var(_))) {
                    continue;
                }
                if let MemberType::Struct(c) = &m.ty {
                    if c == root {
                        return false;
                    }
                    if stack.contains(c) {
                        continue;
                    }
                    stack.push(c.clone());
                    let ok = walk(schema, c, root, stack);
                    stack.pop();
                    if !ok {
                        return false;
                    }
                }
            }
            true
        }
        if walk(self, &s.name, &s.name, &mut Vec::new()) {
            Ok(())
        } else {
            Err(SchemaError {
                file: s.file.clone(),
                line: s.line,
                message: format!(
                    "struct {} contains itself outside a variable-length array (infinite size)",
                    s.name
                ),
            })
        }
    }

    /// The recursive fingerprint `lcm-gen` puts in front of every top-level
    /// message: `F(T) = rotl1(base(T) + Σ F(child))` over the struct-typed
    /// members, a type already on the path contributing 0.
    pub(crate) fn fingerprint(&self, t: &TypeName) -> u64 {
        self.fingerprint_with_parents(t, &mut Vec::new())
    }

    fn fingerprint_with_parents(&self, t: &TypeName, parents: &mut Vec<TypeName>) -> u64 {
        if parents.contains(t) {
            return 0;
        }
        let Some(s) = self.structs.get(t) else {
            return 0;
        };
        parents.push(t.clone());
        let mut h = hash::base_hash(s);
        for m in &s.members {
            if let MemberType::Struct(c) = &m.ty {
                h = h.wrapping_add(self.fingerprint_with_parents(c, parents));
            }
        }
        parents.pop();
        h.rotate_left(1)
    }

    /// Smallest possible encoded size of one value of type `t` (body only),
    /// used by decoders to reject array sizes the input cannot hold before
    /// allocating. Variable-length arrays count as empty; a type reached again
    /// through recursion counts as 0.
    pub(crate) fn min_size(&self, t: &TypeName) -> u64 {
        self.min_size_inner(t, &mut Vec::new())
    }

    fn min_size_inner(&self, t: &TypeName, stack: &mut Vec<TypeName>) -> u64 {
        if stack.contains(t) {
            return 0;
        }
        let Some(s) = self.structs.get(t) else {
            return 0;
        };
        stack.push(t.clone());
        let mut total: u64 = 0;
        for m in &s.members {
            let elem = self.elem_min_size_inner(&m.ty, stack);
            total = total.saturating_add(dims_min_size(&m.dims, elem));
        }
        stack.pop();
        total
    }

    /// Smallest encoded size of one element of the given member type.
    pub(crate) fn elem_min_size(&self, ty: &MemberType) -> u64 {
        self.elem_min_size_inner(ty, &mut Vec::new())
    }

    fn elem_min_size_inner(&self, ty: &MemberType, stack: &mut Vec<TypeName>) -> u64 {
        match ty {
            MemberType::Primitive(p) => primitive_size(p),
            MemberType::Struct(t) => self.min_size_inner(t, stack),
        }
    }
}

/// Minimum encoded size of a value with the given dims (outermost first)
/// whose elements have minimum size `elem`.
pub(crate) fn dims_min_size(dims: &[Dim], elem: u64) -> u64 {
    let mut total = elem;
    for d in dims {
        match d {
            Dim::Const { size, .. } => total = total.saturating_mul(*size),
            Dim::Var(_) => return 0,
        }
    }
    total
}

/// Wire size of a primitive; for `string` the minimum (length + NUL).
pub(crate) fn primitive_size(p: &str) -> u64 {
    match p {
        "int8_t" | "byte" | "boolean" => 1,
        "int16_t" => 2,
        "int32_t" | "float" => 4,
        "int64_t" | "double" => 8,
        "string" => 5,
        _ => 0,
    }
}

/// Parse an integer literal as `lcm-gen` accepts it (decimal or `0x` hex,
/// optional sign).
pub(crate) fn parse_int_literal(text: &str) -> Option<i128> {
    let (neg, body) = match text.strip_prefix('-') {
        Some(rest) => (true, rest),
        None => (false, text.strip_prefix('+').unwrap_or(text)),
    };
    let v = if let Some(hex) = body.strip_prefix("0x").or_else(|| body.strip_prefix("0X")) {
        i128::from_str_radix(hex, 16).ok()?
    } else {
        body.parse::<i128>().ok()?
    };
    Some(if neg { -v } else { v })
}

fn check_constant(c: &Constant) -> Result<(), String> {
    let range = match c.ty.as_str() {
        "int8_t" => Some((i8::MIN as i128, i8::MAX as i128)),
        "int16_t" => Some((i16::MIN as i128, i16::MAX as i128)),
        "int32_t" => Some((i32::MIN as i128, i32::MAX as i128)),
        "int64_t" => Some((i64::MIN as i128, i64::MAX as i128)),
        "float" | "double" => None,
        other => {
            return Err(format!(
                "constant `{}` has unsupported type `{}`",
                c.name, other
            ));
        }
    };
    match range {
        Some((lo, hi)) => {
            let v = parse_int_literal(&c.value_text).ok_or_else(|| {
                format!(
                    "constant `{}`: `{}` is not an integer",
                    c.name, c.value_text
                )
            })?;
            if v < lo || v > hi {
                return Err(format!(
                    "constant `{}`: {} does not fit {}",
                    c.name, c.value_text, c.ty
                ));
            }
        }
        None => {
            let v: f64 = c.value_text.parse().map_err(|_| {
                format!("constant `{}`: `{}` is not a number", c.name, c.value_text)
            })?;
            if !v.is_finite() {
                return Err(format!("constant `{}` is not finite", c.name));
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn schema(src: &str) -> Schema {
        Schema::new(parse_file(src, "t.lcm").expect("parse")).expect("schema")
    }

    fn tn(p: &str, n: &str) -> TypeName {
        TypeName {
            package: p.into(),
            name: n.into(),
        }
    }

    #[test]
    fn notes_example_base_hash() {
        let s =
            schema("struct pose_t { int64_t utime; double position[3]; double orientation[4]; }");
        let st = &s.structs[&tn("", "pose_t")];
        assert_eq!(hash::base_hash(st), 0xa4a05c696026db9c);
        // F(T) for a struct without struct members is rotl1(base).
        assert_eq!(
            s.fingerprint(&st.name),
            0xa4a05c696026db9cu64.rotate_left(1)
        );
    }

    #[test]
    fn recursive_hash_matches_lcm_gen_output() {
        // Value printed by lcm-gen 1.5.3 (python backend) for this file.
        let s = schema(
            "package foo;
             struct pose_t { int64_t utime; double position[3]; double orientation[4]; }
             struct b_t { const int8_t A = 1, B=2; int32_t n; pose_t p[n][2]; boolean ok;
                          string s[n]; foo.pose_t q; }",
        );
        let b = &s.structs[&tn("foo", "b_t")];
        assert_eq!(hash::base_hash(b), 0x595e2a3f7b55173d);
        let pose = s.fingerprint(&tn("foo", "pose_t"));
        let expect = 0x595e2a3f7b55173du64
            .wrapping_add(pose)
            .wrapping_add(pose)
            .rotate_left(1);
        assert_eq!(s.fingerprint(&b.name), expect);
    }

    #[test]
    fn recursion_terminates() {
        let s = schema("package p; struct node_t { int32_t n; node_t kids[n]; }");
        let t = tn("p", "node_t");
        let base = hash::base_hash(&s.structs[&t]);
        assert_eq!(s.fingerprint(&t), base.rotate_left(1));
        assert_eq!(s.min_size(&t), 4);
    }

    #[test]
    fn rejects_bad_schemas() {
        let bad = [
            ("struct a_t { int32_t x; int32_t x; }", "duplicate"),
            ("struct a_t { double v[n]; int32_t n; }", "earlier member"),
            ("struct a_t { double n; double v[n]; }", "scalar integer"),
            ("struct a_t { b_t b; }", "unknown type"),
            ("struct a_t { a_t inner; }", "infinite"),
            (
                "struct a_t { const int8_t K = 300; int8_t x; }",
                "does not fit",
            ),
            ("struct a_t { int32_t v[0]; }", "out of range"),
        ];
        for (src, want) in bad {
            let parsed = parse_file(src, "t.lcm").expect("parse");
            let e = Schema::new(parsed).expect_err(src).to_string();
            assert!(e.contains(want), "{src}: {e}");
        }
    }

    #[test]
    fn min_sizes() {
        let s = schema(
            "package p; struct a_t { int8_t a; string s; float f[2][3]; int16_t n; double d[n]; }
             struct b_t { a_t two[2]; boolean ok; }",
        );
        assert_eq!(s.min_size(&tn("p", "a_t")), 1 + 5 + 24 + 2);
        assert_eq!(s.min_size(&tn("p", "b_t")), 2 * 32 + 1);
    }
}
