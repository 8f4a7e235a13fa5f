#!/usr/bin/env bash
# The whole test suite: installs what the tests talk to (idempotent), then runs every test of
# the workspace with the MILP baseline. Usage: ./scripts/test.sh
# (The default feature set builds a different dependency graph; building it here too doubled
# the CI's build time and disk, so it is left to `cargo run --release`, which builds it.)
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install-test-deps.sh
cargo test --workspace --all-targets --features milp
