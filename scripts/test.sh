#!/usr/bin/env bash
# The whole test suite: installs what the tests talk to (idempotent), then runs every test of
# the workspace. Usage: ./scripts/test.sh
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install-test-deps.sh
cargo test --workspace --all-targets --features milp
