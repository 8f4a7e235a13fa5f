//! Build-script part: Rust structs for the embedded ROS 1 messages and services, generated from
//! their parsed `.msg`/`.srv` definitions. One file per package (`ros_types_<pkg>.rs`, and
//! `ros_srvs_<pkg>.rs` for its services) is included into the package's module of `msgs.rs`,
//! which adds what a definition cannot say (helper constants, enums).

use std::collections::HashMap;
use std::fmt::Write as _;

use crate::msgspec::{ArrayLen, FieldSpec, MsgRegistry, MsgSpec};

/// The Rust name of a message type (`std_msgs/String` would shadow `String`).
fn rust_name(full: &str) -> String {
    match full {
        "std_msgs/String" => "StringMsg".to_string(),
        _ => full.rsplit('/').next().unwrap_or(full).to_string(),
    }
}

/// Rust keywords used as field names get a trailing underscore.
fn field_name(name: &str) -> String {
    match name {
        "type" | "match" | "loop" | "move" | "ref" | "self" | "use" | "mod" | "fn" => {
            format!("{name}_")
        }
        _ => name.to_string(),
    }
}

fn builtin(base: &str) -> Option<&'static str> {
    Some(match base {
        "bool" => "bool",
        "int8" => "i8",
        // The deprecated aliases are one byte on the wire; the bridge reads them unsigned.
        "uint8" | "char" | "byte" => "u8",
        "int16" => "i16",
        "uint16" => "u16",
        "int32" => "i32",
        "uint32" => "u32",
        "int64" => "i64",
        "uint64" => "u64",
        "float32" => "f32",
        "float64" => "f64",
        "string" => "String",
        "time" => "RosTime",
        "duration" => "RosDuration",
        _ => return None,
    })
}

/// The Rust type of an element of `base`, as written inside package `pkg`'s module.
fn element_type(base: &str, pkg: &str) -> String {
    if let Some(t) = builtin(base) {
        return t.to_string();
    }
    let owner = base.split('/').next().unwrap_or(pkg);
    if owner == pkg {
        rust_name(base)
    } else {
        format!("super::{owner}::{}", rust_name(base))
    }
}

fn field_type(f: &FieldSpec, pkg: &str) -> String {
    let t = element_type(&f.base_type, pkg);
    match f.array {
        ArrayLen::Scalar => t,
        ArrayLen::Unbounded => format!("Vec<{t}>"),
        ArrayLen::Fixed(n) => format!("[{t}; {n}]"),
    }
}

/// Whether values of `spec` are plain data (`Copy`).
fn is_copy(reg: &MsgRegistry, spec: &MsgSpec) -> bool {
    spec.fields.iter().all(|f| {
        let element = match builtin(&f.base_type) {
            Some("String") => false,
            Some(_) => true,
            None => reg.get(&f.base_type).is_some_and(|s| is_copy(reg, s)),
        };
        element && f.array != ArrayLen::Unbounded
    })
}

/// Whether a fixed array longer than 32 elements (no derived `Default`) is among the fields.
fn needs_manual_default(spec: &MsgSpec) -> bool {
    spec.fields
        .iter()
        .any(|f| matches!(f.array, ArrayLen::Fixed(n) if n > 32))
}

/// The trailing `# comment` of each field and constant line, by name.
fn comments(text: &str) -> HashMap<String, String> {
    let mut out = HashMap::new();
    for line in text.lines() {
        let Some((code, comment)) = line.split_once('#') else {
            continue;
        };
        let comment = comment.trim();
        let code = code.split('=').next().unwrap_or("");
        if let Some(name) = code.split_whitespace().nth(1)
            && !comment.is_empty()
        {
            out.insert(name.to_string(), comment.to_string());
        }
    }
    out
}

fn doc(text: &str) -> String {
    format!("/// {text}")
}

/// The struct (and its constants) for `spec`, in package `pkg`'s module; `message` adds the
/// `RosMessage` impl with the build-time md5 and definition constants `const_prefix`_MD5 and
/// `_DEFINITION`.
fn emit_struct(reg: &MsgRegistry, spec: &MsgSpec, pkg: &str, message: Option<&str>) -> String {
    let mut s = String::new();
    let name = rust_name(&spec.full_name);
    let notes = comments(&spec.text);
    if spec.fields.is_empty() {
        let _ = writeln!(
            s,
            "/// `{}` (generated; no fields).\n\
             #[derive(Debug, Clone, Copy, Default, PartialEq)]\n\
             pub struct {name};\n\n\
             impl RosWire for {name} {{\n    const MIN_WIRE_SIZE: usize = 0;\n    \
             fn encode(&self, _out: &mut Vec<u8>) {{}}\n    \
             fn decode(_r: &mut WireReader<'_>) -> Result<Self, RosDecodeError> {{\n        \
             Ok(Self)\n    }}\n}}\n",
            spec.full_name
        );
    } else {
        let mut derives = Vec::new();
        if !needs_manual_default(spec) {
            derives.push("Default");
        }
        if is_copy(reg, spec) {
            derives.push("Copy");
        }
        s.push_str("ros_struct! {\n");
        let _ = writeln!(
            s,
            "    /// `{}` (generated from its definition).",
            spec.full_name
        );
        if !derives.is_empty() {
            let _ = writeln!(s, "    #[derive({})]", derives.join(", "));
        }
        let _ = writeln!(s, "    pub struct {name} {{");
        for f in &spec.fields {
            let note = notes
                .get(&f.name)
                .cloned()
                .unwrap_or_else(|| format!("`{} {}`", f.type_text, f.name));
            let _ = writeln!(s, "        {}", doc(&note));
            let _ = writeln!(
                s,
                "        pub {}: {},",
                field_name(&f.name),
                field_type(f, pkg)
            );
        }
        s.push_str("    }\n}\n");
        if needs_manual_default(spec) {
            let _ = writeln!(
                s,
                "\nimpl Default for {name} {{\n    fn default() -> Self {{\n        Self {{"
            );
            for f in &spec.fields {
                let value = match f.array {
                    ArrayLen::Fixed(n) => format!("[Default::default(); {n}]"),
                    _ => "Default::default()".to_string(),
                };
                let _ = writeln!(s, "            {}: {value},", field_name(&f.name));
            }
            s.push_str("        }\n    }\n}\n");
        }
    }
    if !spec.constants.is_empty() {
        let _ = writeln!(s, "\nimpl {name} {{");
        for c in &spec.constants {
            let ty = builtin(&c.type_name).unwrap_or("u8");
            let (ty, value) = if ty == "String" {
                ("&'static str", format!("{:?}", c.value_text))
            } else {
                (ty, c.value_text.clone())
            };
            let note = notes
                .get(&c.name)
                .cloned()
                .unwrap_or_else(|| format!("`{}` constant.", c.name));
            let _ = writeln!(s, "    {}", doc(&note));
            let _ = writeln!(s, "    pub const {}: {ty} = {value};", c.name);
        }
        s.push_str("}\n");
    }
    if let Some(prefix) = message {
        let _ = writeln!(
            s,
            "ros_message!({name}, {:?}, g::{prefix}_MD5, g::{prefix}_DEFINITION);\n",
            spec.full_name
        );
    }
    s
}

/// The generated files: `(file name, contents)`, one per package with messages and one per
/// package with services. `const_name` gives the prefix of a message's build-time constants.
pub(crate) fn emit(
    reg: &MsgRegistry,
    msgs: &[(String, String)],
    srvs: &[(String, String)],
    const_name: impl Fn(&str, &str) -> String,
) -> Vec<(String, String)> {
    let header = "// Generated by build.rs (build_types.rs) from msg/: do not edit.\n\n";
    let mut files: Vec<(String, String)> = Vec::new();
    let mut add = |file: String, text: String| match files.iter_mut().find(|(f, _)| *f == file) {
        Some((_, body)) => body.push_str(&text),
        None => files.push((file, format!("{header}{text}"))),
    };
    for (pkg, name) in msgs {
        let spec = reg
            .get(&format!("{pkg}/{name}"))
            .expect("registered message");
        let prefix = const_name(pkg, name);
        add(
            format!("ros_types_{pkg}.rs"),
            emit_struct(reg, spec, pkg, Some(&prefix)),
        );
    }
    for (pkg, name) in srvs {
        let srv = reg
            .get_srv(&format!("{pkg}/{name}"))
            .expect("registered service");
        let text = format!(
            "{}\n{}\n",
            emit_struct(reg, &srv.request, pkg, None),
            emit_struct(reg, &srv.response, pkg, None)
        );
        add(format!("ros_srvs_{pkg}.rs"), text);
    }
    files
}
