# Joins the shards of eval-indexed-job.yaml into /runs/$RUN/merged: `tinynav merge` names a
# missing shard and refuses mismatched or overlapping ones, so this Job fails rather than
# publish a partial table. Apply it after the eval Job completed (deploy/k8s/run.sh does).
apiVersion: batch/v1
kind: Job
metadata:
  name: tinynav-merge
  labels:
    app.kubernetes.io/name: tinynav
    app.kubernetes.io/component: merge
spec:
  backoffLimit: 0
  template:
    metadata:
      labels:
        app.kubernetes.io/name: tinynav
        app.kubernetes.io/component: merge
    spec:
      restartPolicy: Never
      containers:
        - name: merge
          image: tinynav:latest
          imagePullPolicy: IfNotPresent
          env:
            - name: RUN
              value: standard-tinynav
          command: ["/bin/sh", "-c"]
          args:
            - exec tinynav merge /runs/$RUN/shard-* --out /runs/$RUN/merged
          resources:
            requests:
              cpu: "1"
              memory: 1Gi
          volumeMounts:
            - name: runs
              mountPath: /runs
      volumes:
        - name: runs
          persistentVolumeClaim:
            claimName: tinynav-runs
