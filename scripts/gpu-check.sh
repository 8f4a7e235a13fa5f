#!/usr/bin/env bash
# The GPU check for a machine with a GPU (it also runs on Mesa lavapipe): the wgpu parity tests,
# the same plan on both backends for one seed, cap and leaf batch, and the rollout and search
# benchmarks on both backends, written as one JSON report.
#
#   scripts/gpu-check.sh [REPORT.json]      (default out/gpu-check.json)
#   PROFILE=dev scripts/gpu-check.sh        (a debug build: quicker to build, slower to run)
#   GPU_CHECK_Z="50" GPU_CHECK_BATCH=64 …   (a lighter benchmark, e.g. on lavapipe;
#                                            GPU_CHECK_BIG_BATCH sets the z = 4096 batch)
#   GPU_CHECK_SEARCH_S=5                    (seconds per search in `bench search`, default 10)
#
# Meant to take under 5 minutes once built on a GPU workstation; heavy sweeps stay in
# `umbrella bench`. Exits non-zero when a parity test fails, the plans differ, or a batch of
# the GPU plan fell back to the CPU (a failed self-check, a spot-check dispute, a device
# failure, an unsupported problem; only the counted batches past a software adapter's loop
# limit are allowed). The parity tests fail on any such fallback too. UMBRELLA_GPU_ARITHMETIC=
# lossy runs the kernels' lossy-arithmetic build (a stand-in for hardware rounding on lavapipe).
set -euo pipefail
cd "$(dirname "$0")/.."
report="${1:-out/gpu-check.json}"
profile="${PROFILE:-release}"
dir=$([ "$profile" = dev ] && echo debug || echo "$profile")
bin="target/$dir/umbrella"
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
mkdir -p "$(dirname "$report")"

echo "building ($profile)…"
cargo build --profile "$profile" --bin umbrella --quiet

# Parity tests: each "name": {"passed": bool, "seconds": s}.
tests=""
failed=0
for t in "gpu_rollouts:wgpu_parity" "planner:gpu_parity"; do
  pkg=${t%%:*}
  name=${t##*:}
  echo "test $pkg/$name…"
  start=$(date +%s)
  if CI=true cargo test --profile "$profile" --quiet -p "$pkg" --test "$name" >"$work/$name.log" 2>&1; then
    passed=true
  else
    passed=false
    failed=1
    tail -n 30 "$work/$name.log" >&2
  fi
  tests+="${tests:+, }\"$pkg/$name\": {\"passed\": $passed, \"seconds\": $(($(date +%s) - start))}"
done

# One search on each backend with the same seed, cap and leaf batch: the same plan. The
# budget is far beyond what the cap needs, so that the cap, not the clock, ends both searches
# (a software adapter is much slower than the CPU).
for b in cpu gpu; do
  "$bin" plan --scene scene-1 --iterations 200 --leaf-batch 16 --predictor cv --budget 600 \
    --backend "$b" --json >"$work/plan-$b.json" 2>"$work/plan-$b.err"
done
# The plans (robots' steps), η and node counts must agree; the timings may not.
plans_equal=$(python3 - "$work/plan-cpu.json" "$work/plan-gpu.json" <<'PY'
import json, sys
a, b = (json.load(open(p)) for p in sys.argv[1:3])
same = a["robots"] == b["robots"] and a["nodes"] == b["nodes"] \
    and abs(a["eta"] - b["eta"]) <= 1e-4 * max(abs(a["eta"]), 1.0)
print("true" if same else "false")
PY
)
[ "$plans_equal" = true ] || failed=1
# Fallbacks of the GPU plan: every line saying that batches ran on the CPU instead, or that a
# spot check disputed plans, except a software adapter's (lavapipe's) loop limit.
fallbacks=$(grep -E "on the CPU backend|falling back to the CPU|spot check found" \
  "$work/plan-gpu.err" | grep -vc "software adapter whose loop limit" || true)
if [ "$fallbacks" -ne 0 ]; then
  failed=1
  cat "$work/plan-gpu.err" >&2
fi

# Rollout throughput, both backends: one JSON object per (backend, z, batch); z = 4096 (the
# kernels' largest, top-k CVaR) with a smaller batch so that the CPU side stays short.
runs=()
for z in ${GPU_CHECK_Z:-50 1000}; do
  runs+=("$z:${GPU_CHECK_BATCH:-1024,4096}")
done
runs+=("4096:${GPU_CHECK_BIG_BATCH:-256}")
bench=""
for b in cpu gpu; do
  for zb in "${runs[@]}"; do
    z=${zb%%:*}
    batches=${zb#*:}
    echo "bench rollouts --backend $b --z $z --batch $batches…"
    while IFS= read -r line; do
      bench+="${bench:+, }$line"
    done < <("$bin" bench rollouts --backend "$b" --z "$z" --batch "$batches" --repeat 3 --json \
      2>>"$work/bench.err")
  done
done

# The search on both backends side by side (time to the first plan and to within 1 %).
echo "bench search…"
"$bin" bench search --budget "${GPU_CHECK_SEARCH_S:-10}" --json >"$work/search.json" 2>>"$work/bench.err"

adapter=$(grep -o '"adapter":"[^"]*","backend":"gpu"' <<<"$bench" | head -n 1 | cut -d'"' -f4)
notes=$(grep -h "warning\|note" "$work"/*.err 2>/dev/null | sort -u | sed 's/\\/\\\\/g; s/"/\\"/g' \
  | awk '{printf "%s\"%s\"", (NR > 1 ? ", " : ""), $0}')
cat >"$report" <<EOF
{
  "adapter": "${adapter}",
  "profile": "${profile}",
  "date": "$(date -u +%Y-%m-%dT%H:%M:%SZ)",
  "commit": "$(git rev-parse --short HEAD 2>/dev/null || echo unknown)",
  "tests": {${tests}},
  "plans_equal_for_seed_cap_and_leaf_batch": ${plans_equal},
  "fallbacks": ${fallbacks},
  "arithmetic": "${UMBRELLA_GPU_ARITHMETIC:-exact}",
  "bench_rollouts": [${bench}],
  "bench_search": $(cat "$work/search.json"),
  "notes": [${notes}]
}
EOF
echo "report: $report"
exit "$failed"
