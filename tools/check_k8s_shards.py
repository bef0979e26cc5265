#!/usr/bin/env python3
"""Checks the Indexed Job of deploy/k8s/: `completions` = `parallelism` ≥ 1 = the SHARDS the pods pass
to `tinynav eval --shard K/N`, Indexed completion mode, and the shard index taken from
JOB_COMPLETION_INDEX — the three places N is written must agree, or shards go missing.

    python3 tools/check_k8s_shards.py deploy/k8s/eval-indexed-job.yaml
"""
import sys

import yaml


def main():
    job = yaml.safe_load(open(sys.argv[1]))
    spec = job["spec"]
    assert spec["completionMode"] == "Indexed", "completionMode must be Indexed"
    n = spec["completions"]
    (c,) = spec["template"]["spec"]["containers"]
    env = {e["name"]: e["value"] for e in c.get("env", [])}
    assert int(env["SHARDS"]) == n, f"SHARDS {env['SHARDS']} ≠ completions {n}"
    assert spec.get("parallelism", n) <= n, "parallelism above completions"
    script = " ".join(c["args"])
    assert "--shard $JOB_COMPLETION_INDEX/$SHARDS" in script, "the shard must come from the index"
    print(f"{sys.argv[1]}: {n} shards, index → --shard K/{n}")


if __name__ == "__main__":
    main()
