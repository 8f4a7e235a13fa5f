#!/usr/bin/env bash
# The whole test suite: installs what the tests talk to (idempotent), then runs every test of
# the workspace with the MILP baseline, then checks the default feature set (what
# `cargo run --release -- run` builds). Usage: ./scripts/test.sh
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install-test-deps.sh
cargo test --workspace --all-targets --features milp
# Default features (no MILP): everything must build, and the CLI tests whose behaviour depends
# on the features run again. The rest of the suite is the same code and ran above; running it
# twice would double the CI time. `--workspace` keeps the feature resolution of the build, so
# the tests reuse its artifacts.
cargo build --workspace --all-targets
cargo test --workspace --test experiments_cli --test cli
