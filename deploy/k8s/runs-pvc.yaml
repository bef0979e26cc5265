# The shared volume the shards and the merge write to (ReadWriteMany: the eval pods run on
# several nodes at once). Set storageClassName to one of the cluster's RWX classes (NFS, CephFS).
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: tinynav-runs
  labels:
    app.kubernetes.io/name: tinynav
spec:
  accessModes: ["ReadWriteMany"]
  resources:
    requests:
      storage: 10Gi
