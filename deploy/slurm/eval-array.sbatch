#!/bin/bash
# One shard of a sharded evaluation, as a Slurm array task: task K of an array of N runs
# `tinynav eval --shard K/N` into OUT/shard-K. A shard whose summary.md exists is complete and is
# skipped, so resubmitting the array reruns only the shards that did not finish.
#   sbatch --array=0-$((N-1)) deploy/slurm/eval-array.sbatch OUT EVAL-ARGS...
# (deploy/slurm/submit.sh also queues the dependent merge.) TINYNAV = the CLI binary (default
# `tinynav` on PATH); the GPU backend needs a Vulkan driver on the node (lavapipe works).
#SBATCH --job-name=tinynav-eval
#SBATCH --cpus-per-task=1
#SBATCH --output=tinynav-eval-%A_%a.out
set -euo pipefail
out=$1
shift
k=$((SLURM_ARRAY_TASK_ID - ${SLURM_ARRAY_TASK_MIN:-0}))
n=${SLURM_ARRAY_TASK_COUNT}
dir="$out/shard-$k"
if [ -f "$dir/summary.md" ]; then
  echo "shard $k/$n already complete: $dir"
  exit 0
fi
exec "${TINYNAV:-tinynav}" eval --shard "$k/$n" --out "$dir" "$@"
