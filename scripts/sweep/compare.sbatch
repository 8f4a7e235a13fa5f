#!/usr/bin/env bash
# A `compare` sweep as a Slurm job array: array task K of N runs shard K/N and writes its raw
# results to part-K.json; `umbrella merge` then prints what the unsharded run would, to the bit.
#
#   sbatch --array=1-20 scripts/sweep/compare.sbatch --scene scene-1 --mode online --samples 500
#   umbrella merge sweep/part-*.json --json > table1-online.json      # once every task is done
#
# Any array range works (0-19 as well as 1-20): K counts from the range's first index. Set
# UMBRELLA to the binary if it is not on PATH, SWEEP_DIR for the parts (default: sweep/).
#SBATCH --job-name=umbrella-compare
#SBATCH --array=1-20
#SBATCH --cpus-per-task=2
#SBATCH --output=slurm-%A_%a.out
set -euo pipefail

: "${SLURM_ARRAY_TASK_ID:?not a Slurm array task: submit with sbatch --array=1-N}"
: "${SLURM_ARRAY_TASK_COUNT:?not a Slurm array task: submit with sbatch --array=1-N}"
first="${SLURM_ARRAY_TASK_MIN:-1}"
k=$((SLURM_ARRAY_TASK_ID - first + 1))
n=$SLURM_ARRAY_TASK_COUNT
if [ "$k" -lt 1 ] || [ "$k" -gt "$n" ]; then
  echo "compare.sbatch: array task $SLURM_ARRAY_TASK_ID is outside the array's $n tasks from $first" >&2
  exit 2
fi
dir="${SWEEP_DIR:-sweep}"
mkdir -p "$dir"
exec "${UMBRELLA:-umbrella}" compare "$@" --shard "$k/$n" --partial "$dir/part-$k.json"
