//! The `umbrella` command-line interface.
fn main() {}
