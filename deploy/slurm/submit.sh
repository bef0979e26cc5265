#!/bin/sh
# Queues a sharded evaluation on Slurm: an array of N eval shards, then the merge as a job that
# runs once all of them ended well.
#   sh deploy/slurm/submit.sh [--wait] N OUT EVAL-ARGS...
# e.g. sh deploy/slurm/submit.sh 20 /shared/runs/std --suite standard --planner tinynav
# --wait returns when the merge has ended (its exit status is the merge's). Extra sbatch options
# (partition, account, time) go in SBATCH_* environment variables, which sbatch reads itself.
set -eu
here=$(cd "$(dirname "$0")" && pwd)
wait=""
if [ "${1:-}" = "--wait" ]; then wait="--wait"; shift; fi
if [ $# -lt 2 ]; then
  echo "usage: $0 [--wait] N OUT EVAL-ARGS..." >&2
  exit 2
fi
n=$1 out=$2
shift 2
mkdir -p "$out"
array=$(sbatch --parsable --array=0-$((n - 1)) --chdir "$out" "$here/eval-array.sbatch" "$out" "$@")
echo "eval array: job $array ($n shards) → $out/shard-*"
merge=$(sbatch --parsable $wait --dependency=afterok:"$array" --kill-on-invalid-dep=yes \
  --chdir "$out" "$here/merge.sbatch" "$out")
echo "merge: job $merge → $out/merged"
