# A sharded evaluation as a Kubernetes Indexed Job: pod K (JOB_COMPLETION_INDEX) runs
# `tinynav eval --shard K/N` into /runs/$RUN/shard-K on a shared volume; a finished shard
# (summary.md present) is skipped, so a retried pod or a re-applied Job redoes only what is missing.
# N is `completions` here AND in SHARDS below: change both. deploy/k8s/run.sh applies this, waits
# for it, then applies merge-job.yaml. The image: deploy/Dockerfile.
apiVersion: batch/v1
kind: Job
metadata:
  name: tinynav-eval
  labels:
    app.kubernetes.io/name: tinynav
    app.kubernetes.io/component: eval
spec:
  completionMode: Indexed
  completions: 4
  parallelism: 4
  backoffLimitPerIndex: 2
  maxFailedIndexes: 0
  template:
    metadata:
      labels:
        app.kubernetes.io/name: tinynav
        app.kubernetes.io/component: eval
    spec:
      restartPolicy: Never
      containers:
        - name: eval
          image: tinynav:latest
          imagePullPolicy: IfNotPresent
          env:
            - name: SHARDS
              value: "4"
            - name: RUN
              value: standard-tinynav
            - name: EVAL_ARGS
              value: "--suite standard --planner tinynav"
          command: ["/bin/sh", "-c"]
          args:
            - >-
              dir=/runs/$RUN/shard-$JOB_COMPLETION_INDEX;
              if [ -f $dir/summary.md ]; then echo "shard $JOB_COMPLETION_INDEX done"; exit 0; fi;
              exec tinynav eval --shard $JOB_COMPLETION_INDEX/$SHARDS --out $dir $EVAL_ARGS
          resources:
            requests:
              cpu: "2"
              memory: 4Gi
            limits:
              memory: 8Gi
          volumeMounts:
            - name: runs
              mountPath: /runs
      volumes:
        - name: runs
          persistentVolumeClaim:
            claimName: tinynav-runs
