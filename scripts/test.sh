#!/usr/bin/env bash
# The whole test suite: installs what the tests talk to (idempotent), runs every test of the
# workspace with the MILP baseline, then builds the default feature set (what the README's
# `cargo run --release` builds, without MILP) and runs the CLI tests whose behaviour depends on
# it, and checks that the bridges' libraries stay light. Usage: ./scripts/test.sh
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install-test-deps.sh
cargo test --workspace --all-targets --features milp
# Default features: `compare` must skip MILP with a message saying how to build it.
cargo test --workspace --test cli --test experiments_cli
bash scripts/check-light-crates.sh
