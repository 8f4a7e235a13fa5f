//! Rust code emitter for a validated [`Schema`].
//!
//! The output is meant to be `include!`d inside the library's `types` module
//! (paths to generated types are emitted as `crate::types::...`); it relies on
//! the runtime in `crate::codec`.
//!
//! Naming: package `umbrella` becomes module `umbrella` (dots become `_`), LCM
//! struct `dispatch_t` becomes `Dispatch` (a trailing `_t` is dropped and the
//! rest is CamelCased), members keep their names (Rust keywords get `r#`, or a
//! trailing `_` where `r#` is not allowed). Arrays: a fixed dimension `[3]` is a
//! Rust array, a variable one `[n]` a `Vec`, outermost first (`float m[n][3]`
//! is `Vec<[f32; 3]>`).

use super::{Dim, Member, MemberType, Schema, SchemaError, Struct, TypeName, dims_min_size};
use std::collections::{BTreeMap, HashSet};
use std::fmt::Write;

const KEYWORDS: &[&str] = &[
    "as", "break", "const", "continue", "else", "enum", "extern", "false", "fn", "for", "if",
    "impl", "in", "let", "loop", "match", "mod", "move", "mut", "pub", "ref", "return", "static",
    "struct", "trait", "true", "type", "unsafe", "use", "where", "while", "async", "await", "dyn",
    "abstract", "become", "box", "do", "final", "macro", "override", "priv", "typeof", "unsized",
    "virtual", "yield", "try", "gen",
];

/// Rust identifier for an LCM member name.
pub(crate) fn rust_field(name: &str) -> String {
    match name {
        "self" | "Self" | "super" | "crate" | "_" => format!("{name}_"),
        n if KEYWORDS.contains(&n) => format!("r#{n}"),
        n => n.to_string(),
    }
}

/// Rust type name for an LCM struct name (`optitrack_frame_t` → `OptitrackFrame`).
pub(crate) fn rust_type_name(name: &str) -> String {
    let base = name
        .strip_suffix("_t")
        .filter(|b| !b.is_empty())
        .unwrap_or(name);
    let mut out = String::new();
    for part in base.split('_').filter(|p| !p.is_empty()) {
        let mut cs = part.chars();
        if let Some(c) = cs.next() {
            out.push(c.to_ascii_uppercase());
            out.extend(cs);
        }
    }
    if out.is_empty() || out.starts_with(|c: char| c.is_ascii_digit()) {
        out.insert(0, 'T');
    }
    if KEYWORDS.contains(&out.as_str()) || out == "Self" {
        out.push('_');
    }
    out
}

/// Rust module name for an LCM package (empty: the types module itself).
pub(crate) fn rust_module(package: &str) -> String {
    package.replace('.', "_")
}

/// Absolute Rust path of a generated type.
pub(crate) fn rust_path(t: &TypeName) -> String {
    if t.package.is_empty() {
        format!("crate::types::{}", rust_type_name(&t.name))
    } else {
        format!(
            "crate::types::{}::{}",
            rust_module(&t.package),
            rust_type_name(&t.name)
        )
    }
}

fn prim_rust(p: &str) -> &'static str {
    match p {
        "int8_t" => "i8",
        "int16_t" => "i16",
        "int32_t" => "i32",
        "int64_t" => "i64",
        "byte" => "u8",
        "float" => "f32",
        "double" => "f64",
        "string" => "String",
        "boolean" => "bool",
        _ => "()",
    }
}

fn elem_rust(ty: &MemberType) -> String {
    match ty {
        MemberType::Primitive(p) => prim_rust(p).to_string(),
        MemberType::Struct(t) => rust_path(t),
    }
}

fn member_rust_type(m: &Member) -> String {
    let mut ty = elem_rust(&m.ty);
    for d in m.dims.iter().rev() {
        ty = match d {
            Dim::Const { size, .. } => format!("[{ty}; {size}]"),
            Dim::Var(_) => format!("Vec<{ty}>"),
        };
    }
    ty
}

fn lcm_decl(m: &Member) -> String {
    let ty = match &m.ty {
        MemberType::Primitive(p) => p.clone(),
        MemberType::Struct(t) => t.to_string(),
    };
    let dims: String = m
        .dims
        .iter()
        .map(|d| format!("[{}]", d.size_text()))
        .collect();
    format!("{ty} {}{dims}", m.name)
}

/// Escape source comment text for a `///` doc line.
fn doc_escape(s: &str) -> String {
    s.replace('[', "\\[")
        .replace(']', "\\]")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

fn emit_doc(out: &mut String, indent: &str, text: &str) {
    if text.is_empty() {
        let _ = writeln!(out, "{indent}///");
        return;
    }
    for line in text.lines() {
        let line = line.trim_end();
        if line.is_empty() {
            let _ = writeln!(out, "{indent}///");
        } else {
            let _ = writeln!(out, "{indent}/// {line}");
        }
    }
}

fn field_label(s: &Struct, m: &Member) -> String {
    format!("{}.{}", s.name, m.name)
}

/// Generate the whole module text.
pub(crate) fn emit_rust(schema: &Schema) -> Result<String, SchemaError> {
    // Detect Rust name collisions inside one package.
    let mut by_pkg: BTreeMap<&str, Vec<&Struct>> = BTreeMap::new();
    for s in schema.structs.values() {
        by_pkg.entry(s.name.package.as_str()).or_default().push(s);
    }
    for structs in by_pkg.values() {
        let mut names = HashSet::new();
        for s in structs {
            if !names.insert(rust_type_name(&s.name.name)) {
                return Err(SchemaError {
                    file: s.file.clone(),
                    line: s.line,
                    message: format!(
                        "struct {} maps to Rust name {} which another struct of the package already uses",
                        s.name,
                        rust_type_name(&s.name.name)
                    ),
                });
            }
        }
    }

    let mut out = String::new();
    out.push_str(
        "// @generated by lcm_bridge/build.rs from lcm_bridge/lcm/*.lcm. Do not edit.\n\n",
    );
    for (pkg, structs) in &by_pkg {
        let indent = if pkg.is_empty() { "" } else { "    " };
        if !pkg.is_empty() {
            let _ = writeln!(out, "/// Types of LCM package `{pkg}`.");
            let _ = writeln!(out, "pub mod {} {{", rust_module(pkg));
        }
        for s in structs {
            emit_struct(&mut out, schema, s, indent);
        }
        if !pkg.is_empty() {
            out.push_str("}\n\n");
        }
    }
    out.push_str("/// Every generated type, for registries, tests and fuzzing.\n");
    out.push_str("pub const ALL_TYPES: &[crate::codec::TypeInfo] = &[\n");
    for s in schema.structs.values() {
        let p = rust_path(&s.name);
        let _ = writeln!(out, "    crate::codec::TypeInfo::of::<{p}>(\"{p}\"),");
    }
    out.push_str("];\n");
    Ok(out)
}

fn emit_struct(out: &mut String, schema: &Schema, s: &Struct, ind: &str) {
    let rname = rust_type_name(&s.name.name);
    let fp = schema.fingerprint(&s.name);
    let base = super::hash::base_hash(s);
    let lcm_name = s.name.to_string();
    let i2 = format!("{ind}    ");
    let i3 = format!("{ind}        ");
    let i4 = format!("{ind}            ");

    // The struct.
    if let Some(doc) = &s.doc {
        emit_doc(out, ind, &doc_escape(doc));
        emit_doc(out, ind, "");
    }
    emit_doc(
        out,
        ind,
        &format!(
            "LCM type `{lcm_name}` (from `{}`), fingerprint `{fp:#018x}`.",
            s.file
        ),
    );
    let _ = writeln!(out, "{ind}#[derive(Debug, Clone, PartialEq)]");
    let _ = writeln!(out, "{ind}#[allow(non_snake_case)]");
    let _ = writeln!(out, "{ind}pub struct {rname} {{");
    for m in &s.members {
        if let Some(doc) = &m.doc {
            emit_doc(out, &i2, &doc_escape(doc));
            emit_doc(out, &i2, "");
        }
        emit_doc(out, &i2, &format!("LCM: `{}`.", lcm_decl(m)));
        let _ = writeln!(
            out,
            "{i2}pub {}: {},",
            rust_field(&m.name),
            member_rust_type(m)
        );
    }
    let _ = writeln!(out, "{ind}}}\n");

    // Inherent impl: constants and codec shortcuts.
    let _ = writeln!(out, "{ind}#[allow(non_upper_case_globals)]");
    let _ = writeln!(out, "{ind}impl {rname} {{");
    for c in &s.constants {
        if let Some(doc) = &c.doc {
            emit_doc(out, &i2, &doc_escape(doc));
            emit_doc(out, &i2, "");
        }
        emit_doc(
            out,
            &i2,
            &format!("LCM constant `{} {} = {}`.", c.ty, c.name, c.value_text),
        );
        let ty = prim_rust(&c.ty);
        let value = if ty == "f32" || ty == "f64" {
            let v: f64 = c.value_text.parse().unwrap_or(0.0);
            format!("{v:?}")
        } else {
            let v = super::parse_int_literal(&c.value_text).unwrap_or(0);
            format!("{v}")
        };
        let _ = writeln!(out, "{i2}pub const {}: {ty} = {value};", c.name);
    }
    emit_doc(
        out,
        &i2,
        "Fingerprint sent before the body of a top-level message (lcm-gen's recursive hash).",
    );
    let _ = writeln!(out, "{i2}pub const FINGERPRINT: u64 = {fp:#018x};");
    emit_doc(out, &i2, "Fully qualified LCM type name.");
    let _ = writeln!(
        out,
        "{i2}pub const LCM_NAME: &'static str = \"{lcm_name}\";"
    );
    emit_doc(
        out,
        &i2,
        "Encode fingerprint + body. Size members are written from the lengths of the\narrays they size, whatever the fields hold.\n\n# Panics\n\nWhen arrays sized by one member have different lengths, an array is longer than\nits size member's type counts, or a string is longer than `i32::MAX - 1` bytes;\n[`Self::try_encode`] reports these instead.",
    );
    let _ = writeln!(out, "{i2}pub fn encode(&self) -> Vec<u8> {{");
    let _ = writeln!(out, "{i3}crate::codec::LcmMessage::encode(self)");
    let _ = writeln!(out, "{i2}}}");
    emit_doc(
        out,
        &i2,
        "Encode fingerprint + body, reporting values no LCM message can represent\n(arrays sized by one member with different lengths, overlong arrays or strings).",
    );
    let _ = writeln!(
        out,
        "{i2}pub fn try_encode(&self) -> Result<Vec<u8>, crate::codec::EncodeError> {{"
    );
    let _ = writeln!(out, "{i3}crate::codec::LcmMessage::try_encode(self)");
    let _ = writeln!(out, "{i2}}}");
    emit_doc(
        out,
        &i2,
        "Decode a whole message (fingerprint + body, no trailing bytes). Never panics.",
    );
    let _ = writeln!(
        out,
        "{i2}pub fn decode(buf: &[u8]) -> Result<Self, crate::codec::DecodeError> {{"
    );
    let _ = writeln!(out, "{i3}<Self as crate::codec::LcmMessage>::decode(buf)");
    let _ = writeln!(out, "{i2}}}");
    let _ = writeln!(out, "{ind}}}\n");

    // Default.
    let _ = writeln!(out, "{ind}impl Default for {rname} {{");
    let _ = writeln!(out, "{i2}fn default() -> Self {{");
    let _ = writeln!(out, "{i3}Self {{");
    for m in &s.members {
        let _ = writeln!(
            out,
            "{i4}{}: {},",
            rust_field(&m.name),
            default_expr(&m.ty, &m.dims)
        );
    }
    let _ = writeln!(out, "{i3}}}");
    let _ = writeln!(out, "{i2}}}");
    let _ = writeln!(out, "{ind}}}\n");

    // LcmMessage.
    let _ = writeln!(out, "{ind}impl crate::codec::LcmMessage for {rname} {{");
    let _ = writeln!(out, "{i2}const FINGERPRINT: u64 = {fp:#018x};");
    let _ = writeln!(out, "{i2}const BASE_HASH: u64 = {base:#018x};");
    let _ = writeln!(out, "{i2}const LCM_NAME: &'static str = \"{lcm_name}\";");
    let _ = writeln!(
        out,
        "{i2}const MIN_BODY_SIZE: usize = {};",
        schema.min_size(&s.name)
    );
    // encode_body
    let wname = if s.members.is_empty() { "_w" } else { "w" };
    let _ = writeln!(
        out,
        "{i2}fn encode_body(&self, {wname}: &mut Vec<u8>) -> Result<(), crate::codec::EncodeError> {{"
    );
    let counts = size_members(s);
    emit_sizes(out, s, &counts, &i3);
    for m in &s.members {
        let label = field_label(s, m);
        let f = rust_field(&m.name);
        if counts.contains(m.name.as_str()) {
            // A size member: the length of the arrays it sizes (see emit_sizes).
            let _ = writeln!(out, "{i3}w.extend_from_slice(&s_{}.to_be_bytes());", m.name);
            continue;
        }
        let mut code = String::new();
        encode_member(
            &mut code,
            m,
            &format!("self.{f}"),
            false,
            &m.dims,
            0,
            &label,
            &i3,
        );
        out.push_str(&code);
    }
    let _ = writeln!(out, "{i3}Ok(())");
    let _ = writeln!(out, "{i2}}}");
    // decode_body
    let _ = writeln!(
        out,
        "{i2}fn decode_body(r: &mut crate::codec::Reader<'_>) -> Result<Self, crate::codec::DecodeError> {{"
    );
    let _ = writeln!(out, "{i3}r.enter(\"{lcm_name}\")?;");
    for m in &s.members {
        let label = field_label(s, m);
        let expr = decode_expr(schema, m, &m.dims, 0, &label);
        let _ = writeln!(out, "{i3}let f_{} = {expr};", m.name);
    }
    let _ = writeln!(out, "{i3}r.leave();");
    let _ = writeln!(out, "{i3}Ok(Self {{");
    for m in &s.members {
        let _ = writeln!(out, "{i4}{}: f_{},", rust_field(&m.name), m.name);
    }
    let _ = writeln!(out, "{i3}}})");
    let _ = writeln!(out, "{i2}}}");
    let _ = writeln!(out, "{ind}}}\n");

    // Sample.
    let rng = if s.members.is_empty() { "_rng" } else { "rng" };
    let _ = writeln!(out, "{ind}impl crate::codec::Sample for {rname} {{");
    let _ = writeln!(
        out,
        "{i2}fn sample({rng}: &mut crate::codec::SampleRng) -> Self {{"
    );
    if !s.members.is_empty() {
        let _ = writeln!(out, "{i3}rng.enter();");
    }
    for m in &s.members {
        let expr = if counts.contains(m.name.as_str()) {
            format!("rng.count() as {}", elem_rust(&m.ty))
        } else {
            sample_expr(&m.ty, &m.dims)
        };
        let _ = writeln!(out, "{i3}let f_{} = {expr};", m.name);
    }
    if !s.members.is_empty() {
        let _ = writeln!(out, "{i3}rng.leave();");
    }
    let _ = writeln!(out, "{i3}Self {{");
    for m in &s.members {
        let _ = writeln!(out, "{i4}{}: f_{},", rust_field(&m.name), m.name);
    }
    let _ = writeln!(out, "{i3}}}");
    let _ = writeln!(out, "{i2}}}");
    let _ = writeln!(out, "{ind}}}\n");
}

/// Names of the members that size a variable-length array.
fn size_members(s: &Struct) -> HashSet<&str> {
    s.members
        .iter()
        .flat_map(|m| m.dims.iter())
        .filter_map(|d| match d {
            Dim::Var(v) => Some(v.as_str()),
            Dim::Const { .. } => None,
        })
        .collect()
}

/// Emit, at the top of `encode_body`, the value written for each size member
/// `n` as `s_n`: the length of every array (or row, for an inner dimension)
/// it sizes, which must agree, so a size field set by hand can never
/// disagree with what is sent. When no array constrains it (the inner size
/// of an empty outer array) the field's own value is written, as lcm-gen's
/// coders do.
fn emit_sizes(out: &mut String, s: &Struct, counts: &HashSet<&str>, ind: &str) {
    for n in s
        .members
        .iter()
        .filter(|m| counts.contains(m.name.as_str()))
    {
        let member_label = field_label(s, n);
        let _ = writeln!(
            out,
            "{ind}let mut z_{} = crate::codec::SizeOf::new(\"{member_label}\");",
            n.name
        );
        for m in &s.members {
            let label = field_label(s, m);
            for (k, d) in m.dims.iter().enumerate() {
                if !matches!(d, Dim::Var(v) if *v == n.name) {
                    continue;
                }
                // Rows at depth k: k nested loops over the outer dimensions.
                let mut expr = format!("self.{}", rust_field(&m.name));
                let mut code = String::new();
                let mut indent = ind.to_string();
                for level in 0..k {
                    let _ = writeln!(code, "{indent}for v{level} in {expr}.iter() {{");
                    expr = format!("v{level}");
                    indent.push_str("    ");
                }
                let _ = writeln!(
                    code,
                    "{indent}z_{}.observe(\"{label}\", {expr}.len())?;",
                    n.name
                );
                for _ in 0..k {
                    indent.truncate(indent.len() - 4);
                    let _ = writeln!(code, "{indent}}}");
                }
                out.push_str(&code);
            }
        }
        let (ty, lcm_ty) = match &n.ty {
            MemberType::Primitive(p) => (prim_rust(p), p.as_str()),
            MemberType::Struct(_) => ("i64", "int64_t"),
        };
        let _ = writeln!(
            out,
            "{ind}let s_{}: {ty} = z_{}.value(self.{}, \"{lcm_ty}\")?;",
            n.name,
            n.name,
            rust_field(&n.name)
        );
    }
}

fn default_expr(ty: &MemberType, dims: &[Dim]) -> String {
    match dims.first() {
        None => match ty {
            MemberType::Primitive(p) if p == "string" => "String::new()".into(),
            _ => "Default::default()".into(),
        },
        Some(Dim::Var(_)) => "Vec::new()".into(),
        Some(Dim::Const { .. }) => {
            format!("std::array::from_fn(|_| {})", default_expr(ty, &dims[1..]))
        }
    }
}

fn sample_expr(ty: &MemberType, dims: &[Dim]) -> String {
    match dims.first() {
        None => match ty {
            MemberType::Primitive(p) => format!("rng.{}()", prim_rust(p).to_ascii_lowercase()),
            MemberType::Struct(t) => {
                format!("<{} as crate::codec::Sample>::sample(rng)", rust_path(t))
            }
        },
        Some(Dim::Var(v)) => format!(
            "(0..(f_{v} as usize)).map(|_| {}).collect::<Vec<_>>()",
            sample_expr(ty, &dims[1..])
        ),
        Some(Dim::Const { .. }) => {
            format!("std::array::from_fn(|_| {})", sample_expr(ty, &dims[1..]))
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn encode_member(
    out: &mut String,
    m: &Member,
    expr: &str,
    is_ref: bool,
    dims: &[Dim],
    level: usize,
    label: &str,
    ind: &str,
) {
    if dims.is_empty() {
        let line = match &m.ty {
            MemberType::Primitive(p) => match p.as_str() {
                "byte" => format!("w.push({}{expr});", if is_ref { "*" } else { "" }),
                "boolean" => format!("w.push(u8::from({}{expr}));", if is_ref { "*" } else { "" }),
                "string" => format!(
                    "crate::codec::put_string(w, \"{label}\", {}{expr})?;",
                    if is_ref { "" } else { "&" }
                ),
                _ => format!("w.extend_from_slice(&{expr}.to_be_bytes());"),
            },
            MemberType::Struct(_) => format!(
                "crate::codec::LcmMessage::encode_body({}{expr}, w)?;",
                if is_ref { "" } else { "&" }
            ),
        };
        let _ = writeln!(out, "{ind}{line}");
        return;
    }
    // Variable dimensions need no check: their size members were written
    // from these lengths (emit_sizes).
    let is_bytes = matches!(&m.ty, MemberType::Primitive(p) if p == "byte");
    if is_bytes && dims.len() == 1 {
        let _ = writeln!(out, "{ind}w.extend_from_slice(&{expr}[..]);");
        return;
    }
    let v = format!("v{level}");
    let _ = writeln!(out, "{ind}for {v} in {expr}.iter() {{");
    encode_member(
        out,
        m,
        &v,
        true,
        &dims[1..],
        level + 1,
        label,
        &format!("{ind}    "),
    );
    let _ = writeln!(out, "{ind}}}");
}

fn decode_expr(schema: &Schema, m: &Member, dims: &[Dim], level: usize, label: &str) -> String {
    let Some(d) = dims.first() else {
        return match &m.ty {
            MemberType::Primitive(p) => {
                format!("r.read_{}(\"{label}\")?", prim_rust(p).to_ascii_lowercase())
            }
            MemberType::Struct(t) => format!(
                "<{} as crate::codec::LcmMessage>::decode_body(r)?",
                rust_path(t)
            ),
        };
    };
    let count = match d {
        Dim::Const { size, .. } => format!("{size}i64"),
        Dim::Var(v) => format!("f_{v} as i64"),
    };
    let is_bytes = matches!(&m.ty, MemberType::Primitive(p) if p == "byte");
    if is_bytes && dims.len() == 1 {
        return match d {
            Dim::Const { .. } => format!("r.read_byte_array(\"{label}\")?"),
            Dim::Var(_) => format!("r.read_bytes(\"{label}\", {count})?.to_vec()"),
        };
    }
    let min = dims_min_size(&dims[1..], schema.elem_min_size(&m.ty));
    let n = format!("n{level}");
    let v = format!("v{level}");
    let inner = decode_expr(schema, m, &dims[1..], level + 1, label);
    let block = format!(
        "{{ let {n} = r.array_len(\"{label}\", {count}, {min})?; let mut {v} = Vec::with_capacity({n}); for _ in 0..{n} {{ {v}.push({inner}); }} {v} }}"
    );
    match d {
        Dim::Const { .. } => format!("crate::codec::into_array({block}, \"{label}\")?"),
        Dim::Var(_) => block,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names() {
        assert_eq!(rust_type_name("optitrack_frame_t"), "OptitrackFrame");
        assert_eq!(rust_type_name("dispatch_t"), "Dispatch");
        assert_eq!(rust_type_name("_t"), "T");
        assert_eq!(rust_type_name("3d_t"), "T3d");
        assert_eq!(rust_field("type"), "r#type");
        assert_eq!(rust_field("self"), "self_");
        assert_eq!(rust_field("utime"), "utime");
        assert_eq!(rust_module("a.b"), "a_b");
    }

    #[test]
    fn emits_types_and_rejects_name_clashes() {
        let s = Schema::new(
            super::super::parse_file(
                "package p; struct a_t { int32_t n; float m[n][3]; string s[2][n]; }",
                "t.lcm",
            )
            .unwrap(),
        )
        .unwrap();
        let code = emit_rust(&s).unwrap();
        assert!(code.contains("pub m: Vec<[f32; 3]>,"), "{code}");
        assert!(code.contains("pub s: [Vec<String>; 2],"), "{code}");
        // The size member is written from the arrays it sizes (both of them,
        // the inner rows of `s` included), never from the field.
        assert!(
            code.contains("w.extend_from_slice(&s_n.to_be_bytes());"),
            "{code}"
        );
        assert!(!code.contains("self.n.to_be_bytes()"), "{code}");
        assert!(
            code.contains("z_n.observe(\"p.a_t.m\", self.m.len())?;"),
            "{code}"
        );
        assert!(
            code.contains("z_n.observe(\"p.a_t.s\", v0.len())?;"),
            "{code}"
        );
        let clash = Schema::new(
            super::super::parse_file(
                "package p; struct a_t { int8_t x; } struct a { int8_t y; }",
                "t.lcm",
            )
            .unwrap(),
        )
        .unwrap();
        assert!(
            emit_rust(&clash)
                .unwrap_err()
                .to_string()
                .contains("Rust name A")
        );
    }
}
