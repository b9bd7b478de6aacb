# The suite's shared output: every shard's records under scans/, the trained fields under
# fields/ (about 8 MB each, 940 in the full suite), the table and the charts. All shards
# write into it at once, so it must be ReadWriteMany (NFS, CephFS, EFS, Filestore, ...).
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: nirf-eval-results
spec:
  accessModes: ["ReadWriteMany"]
  resources:
    requests:
      storage: 20Gi
