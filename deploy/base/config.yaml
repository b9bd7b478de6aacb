# Settings every component reads from /etc/nirf/nirf.toml (each takes its own sections).
# Secrets never live here: the database URL and the S3 keys come from the nirf-secrets
# Secret, whose keys are the variables NIRF__STORE__DATABASE_URL,
# NIRF__OBJECTS__S3_ACCESS_KEY_ID and NIRF__OBJECTS__S3_SECRET_ACCESS_KEY (deploy/README.md).
apiVersion: v1
kind: ConfigMap
metadata:
  name: nirf-config
data:
  nirf.toml: |
    [ingest]
    listen = "0.0.0.0:50051"
    metrics_listen = "0.0.0.0:9464"
    streams_per_device = 4

    [api]
    listen = "0.0.0.0:8080"

    [worker]
    heartbeat_ms = 10000
    work_dir = "/var/lib/nirf/work"

    [worker.train]
    device = "flex"
    iters = 2000

    [worker.detect]
    stages = "s1,s2"

    [store]
    max_connections = 8

    [store.queue]
    lease_ms = 60000

    [objects]
    url = "s3://nirf-frames/prod"
    s3_region = "eu-west-1"
