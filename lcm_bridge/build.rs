//! Generates Rust types from `lcm/**/*.lcm` into `$OUT_DIR/lcm_types.rs`.
//!
//! lcm-gen has no Rust backend, so the parser, the fingerprint and the emitter
//! live in `codegen/` (shared with the library's unit tests through `#[path]`).

#[path = "codegen/mod.rs"]
#[allow(dead_code)]
mod codegen;

use std::path::{Path, PathBuf};

fn collect(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        panic!("cannot read {}", dir.display());
    };
    let mut paths: Vec<PathBuf> = entries.filter_map(|e| e.ok().map(|e| e.path())).collect();
    paths.sort();
    for p in paths {
        if p.is_dir() {
            println!("cargo:rerun-if-changed={}", p.display());
            collect(&p, out);
        } else if p.extension().is_some_and(|e| e == "lcm") {
            out.push(p);
        }
    }
}

fn main() {
    let manifest =
        PathBuf::from(std::env::var_os("CARGO_MANIFEST_DIR").expect("CARGO_MANIFEST_DIR"));
    let lcm_dir = manifest.join("lcm");
    println!("cargo:rerun-if-changed=build.rs");
    println!("cargo:rerun-if-changed=codegen");
    println!("cargo:rerun-if-changed={}", lcm_dir.display());
    let mut files = Vec::new();
    collect(&lcm_dir, &mut files);
    let mut structs = Vec::new();
    for f in &files {
        println!("cargo:rerun-if-changed={}", f.display());
        let src =
            std::fs::read_to_string(f).unwrap_or_else(|e| panic!("reading {}: {e}", f.display()));
        let rel = f.strip_prefix(&manifest).unwrap_or(f).display().to_string();
        match codegen::parse_file(&src, &rel) {
            Ok(s) => structs.extend(s),
            Err(e) => panic!("LCM parse error: {e}"),
        }
    }
    let schema = codegen::Schema::new(structs).unwrap_or_else(|e| panic!("LCM schema error: {e}"));
    let code =
        codegen::emit::emit_rust(&schema).unwrap_or_else(|e| panic!("LCM codegen error: {e}"));
    let out = PathBuf::from(std::env::var_os("OUT_DIR").expect("OUT_DIR")).join("lcm_types.rs");
    std::fs::write(&out, code).unwrap_or_else(|e| panic!("writing {}: {e}", out.display()));
}
