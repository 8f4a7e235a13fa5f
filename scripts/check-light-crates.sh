#!/usr/bin/env bash
# The bridges' libraries build only what they use: no candle (the RNN predictors), no
# plotters (the figures) and no wgpu or naga (the GPU backend) under lcm_bridge or ros1_bridge, and their wire layers (LCM codec,
# fragments, log; ROS messages, TCPROS, bags) build without the planner at all.
set -euo pipefail
cd "$(dirname "$0")/.."
status=0
for crate in lcm_bridge ros1_bridge; do
    heavy=$(cargo tree -p "$crate" -e normal --prefix none | grep -E '^(candle-core|candle-nn|plotters|ab_glyph|png|safetensors|wgpu|wgpu-core|wgpu-hal|naga) ' | sort -u || true)
    if [ -n "$heavy" ]; then
        echo "error: $crate pulls in $(echo "$heavy" | tr '\n' ' ')" >&2
        status=1
    fi
    if cargo tree -p "$crate" -e normal --no-default-features --prefix none | grep -q '^planner '; then
        echo "error: $crate without its \`link\` feature still depends on the planner" >&2
        status=1
    fi
done
cargo check -q -p lcm_bridge -p ros1_bridge --no-default-features
# The planner, and the rollout engine without its wgpu backend, build on their own (a feature
# that only the workspace's unification turned on would break them).
cargo check -q -p planner
cargo check -q -p gpu_rollouts --no-default-features
[ "$status" -eq 0 ] && echo "light crates: lcm_bridge and ros1_bridge build without candle, plotters, wgpu and naga; their wire layers without the planner; the planner and gpu_rollouts build without wgpu"
exit "$status"
