# NIRF as separate processes on one machine: Postgres, an S3 server (MinIO), the migrations,
# ingest, queue workers and the query API, all from the image of deploy/Dockerfile.
#   docker compose up --build            # ingest on :50051, API on :8080
#   docker compose up --scale worker=4   # four workers claiming from the same queue
# Devices and operators are provisioned with `docker compose run --rm migrate nirf provision ...`.
# The credentials below are for this local stack only.
x-nirf: &nirf
  image: nirf:latest
  build:
    context: .
    dockerfile: deploy/Dockerfile
  environment: &nirf-env
    NIRF__STORE__DATABASE_URL: postgres://nirf:nirf@postgres:5432/nirf
    NIRF__OBJECTS__URL: s3://nirf-frames/local
    NIRF__OBJECTS__S3_ENDPOINT: http://minio:9000
    NIRF__OBJECTS__S3_REGION: us-east-1
    NIRF__OBJECTS__S3_PATH_STYLE: "true"
    NIRF__OBJECTS__S3_ALLOW_HTTP: "true"
    NIRF__OBJECTS__S3_ACCESS_KEY_ID: nirf
    NIRF__OBJECTS__S3_SECRET_ACCESS_KEY: nirf-local-secret
  restart: unless-stopped

services:
  postgres:
    image: postgres:16
    environment:
      POSTGRES_USER: nirf
      POSTGRES_PASSWORD: nirf
      POSTGRES_DB: nirf
    volumes:
      - postgres:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "nirf"]
      interval: 2s
      retries: 30

  minio:
    image: minio/minio:latest
    command: ["server", "/data"]
    environment:
      MINIO_ROOT_USER: nirf
      MINIO_ROOT_PASSWORD: nirf-local-secret
    volumes:
      - minio:/data
    healthcheck:
      test: ["CMD", "mc", "ready", "local"]
      interval: 2s
      retries: 30

  bucket:
    image: minio/mc:latest
    depends_on:
      minio:
        condition: service_healthy
    entrypoint: ["sh", "-c", "mc alias set local http://minio:9000 nirf nirf-local-secret && mc mb --ignore-existing local/nirf-frames"]

  migrate:
    <<: *nirf
    command: ["nirf", "migrate"]
    restart: "no"
    depends_on:
      postgres:
        condition: service_healthy

  ingest:
    <<: *nirf
    command: ["nirf-ingest"]
    ports:
      - "50051:50051"
      - "9464:9464"
    depends_on: &ready
      migrate:
        condition: service_completed_successfully
      bucket:
        condition: service_completed_successfully

  worker:
    <<: *nirf
    command: ["nirf-worker"]
    stop_grace_period: 15m
    environment:
      <<: *nirf-env
      NIRF__WORKER__WORK_DIR: /var/lib/nirf/work
    depends_on: *ready

  api:
    <<: *nirf
    command: ["nirf-api"]
    ports:
      - "8080:8080"
    depends_on: *ready

volumes:
  postgres:
  minio:
