#!/bin/sh
# Runs the sharded evaluation on the current kubectl context: the volume, the Indexed Job, a wait
# for it, then the merge Job and a wait for that. Re-running it resumes (finished shards are
# skipped). Jobs are immutable: delete the old ones first (kubectl delete job tinynav-eval
# tinynav-merge) when the arguments change.
set -eu
here=$(cd "$(dirname "$0")" && pwd)
timeout=${TIMEOUT:-24h}
kubectl apply -f "$here/runs-pvc.yaml"
kubectl apply -f "$here/eval-indexed-job.yaml"
kubectl wait --for=condition=complete --timeout="$timeout" job/tinynav-eval
kubectl apply -f "$here/merge-job.yaml"
kubectl wait --for=condition=complete --timeout=1h job/tinynav-merge
kubectl logs job/tinynav-merge
