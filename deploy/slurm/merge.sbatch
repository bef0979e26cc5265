#!/bin/bash
# Joins the shards of deploy/slurm/eval-array.sbatch into OUT/merged (summary.md, results.json,
# png/): run as a job that depends on the array (afterok), so it starts when every shard ended
# well; `tinynav merge` names any shard that is missing and refuses mismatched ones.
#   sbatch --dependency=afterok:ARRAY_JOB_ID deploy/slurm/merge.sbatch OUT
#SBATCH --job-name=tinynav-merge
#SBATCH --cpus-per-task=1
#SBATCH --output=tinynav-merge-%j.out
set -euo pipefail
out=$1
exec "${TINYNAV:-tinynav}" merge "$out"/shard-* --out "$out/merged"
