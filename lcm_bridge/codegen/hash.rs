//! The base hash of a struct, computed like `lcm_struct_hash` in lcm-gen.
//!
//! `v` starts at `0x12345678`; for each member in order it absorbs the member
//! name, the type name when the type is primitive, the number of dimensions,
//! and per dimension its mode (0 constant, 1 variable) and its size as the
//! string written in the source. A string absorbs its length first. One step is
//! `v = ((v << 8) ^ (v >> 55)) + c` on a signed 64-bit `v` (arithmetic shift)
//! with `c` a signed char. Constants and the struct's own name are not hashed.

use super::{MemberType, Struct};

/// One absorption step on the signed 64-bit state.
pub(crate) fn hash_update(v: i64, c: i8) -> i64 {
    (v.wrapping_shl(8) ^ (v >> 55)).wrapping_add(c as i64)
}

/// Absorb a string: its length (as a C `char`) then each byte (signed).
pub(crate) fn hash_string(mut v: i64, s: &str) -> i64 {
    v = hash_update(v, s.len() as i8);
    for b in s.bytes() {
        v = hash_update(v, b as i8);
    }
    v
}

/// The non-recursive hash of one struct.
pub(crate) fn base_hash(s: &Struct) -> u64 {
    let mut v: i64 = 0x12345678;
    for m in &s.members {
        v = hash_string(v, &m.name);
        if let MemberType::Primitive(p) = &m.ty {
            v = hash_string(v, p);
        }
        v = hash_update(v, m.dims.len() as i8);
        for d in &m.dims {
            v = hash_update(v, d.mode());
            v = hash_string(v, d.size_text());
        }
    }
    v as u64
}
