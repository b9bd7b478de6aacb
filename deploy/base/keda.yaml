# Workers scale on queue depth: one replica per train job that is ready or running (a
# worker holds one job at a time), up to the pool's maximum, and down to none when the queue
# is empty. KEDA reads the same jobs table the workers claim from; the queries are
# nirf_store::queue::keda_depth_query for each stage the pool claims (checked by
# tests/tests/deploy.rs). With several triggers KEDA takes the largest.
apiVersion: keda.sh/v1alpha1
kind: ScaledObject
metadata:
  name: nirf-worker-train
spec:
  scaleTargetRef:
    name: nirf-worker-train
  minReplicaCount: 0
  maxReplicaCount: 20
  pollingInterval: 15
  cooldownPeriod: 600
  triggers:
    - type: postgresql
      name: train-queue
      metadata:
        connectionFromEnv: NIRF__STORE__DATABASE_URL
        # nirf_store::queue::keda_depth_query("train"): jobs ready now or running.
        query: "SELECT COUNT(*) FROM jobs WHERE stage = 'train' AND ((state = 'queued' AND run_at_ms <= CAST(EXTRACT(EPOCH FROM clock_timestamp()) * 1000 AS BIGINT)) OR state = 'running')"
        targetQueryValue: "1"
        activationTargetQueryValue: "0"
---
apiVersion: keda.sh/v1alpha1
kind: ScaledObject
metadata:
  name: nirf-worker-analyse
spec:
  scaleTargetRef:
    name: nirf-worker-analyse
  minReplicaCount: 0
  maxReplicaCount: 8
  pollingInterval: 15
  cooldownPeriod: 300
  triggers:
    - type: postgresql
      name: detect-queue
      metadata:
        connectionFromEnv: NIRF__STORE__DATABASE_URL
        # nirf_store::queue::keda_depth_query("detect"): jobs ready now or running.
        query: "SELECT COUNT(*) FROM jobs WHERE stage = 'detect' AND ((state = 'queued' AND run_at_ms <= CAST(EXTRACT(EPOCH FROM clock_timestamp()) * 1000 AS BIGINT)) OR state = 'running')"
        targetQueryValue: "1"
        activationTargetQueryValue: "0"
    - type: postgresql
      name: mesh-queue
      metadata:
        connectionFromEnv: NIRF__STORE__DATABASE_URL
        # nirf_store::queue::keda_depth_query("mesh"): jobs ready now or running.
        query: "SELECT COUNT(*) FROM jobs WHERE stage = 'mesh' AND ((state = 'queued' AND run_at_ms <= CAST(EXTRACT(EPOCH FROM clock_timestamp()) * 1000 AS BIGINT)) OR state = 'running')"
        targetQueryValue: "1"
        activationTargetQueryValue: "0"
