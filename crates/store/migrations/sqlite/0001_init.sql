-- NIRF store, schema version 1 (SQLite).
-- Times are Unix milliseconds (BIGINT) on both backends, so rows read the same everywhere.

CREATE TABLE tenants (
    id          INTEGER PRIMARY KEY,
    name        TEXT NOT NULL UNIQUE,
    created_ms  BIGINT NOT NULL,
    -- Head of the tenant's audit chain: the last sequence number and its hash.
    audit_seq   BIGINT NOT NULL DEFAULT 0,
    audit_hash  TEXT NOT NULL
);

CREATE TABLE sites (
    id          INTEGER PRIMARY KEY,
    tenant_id   BIGINT NOT NULL REFERENCES tenants(id),
    name        TEXT NOT NULL,
    created_ms  BIGINT NOT NULL,
    UNIQUE (tenant_id, name)
);

CREATE TABLE rooms (
    id          INTEGER PRIMARY KEY,
    tenant_id   BIGINT NOT NULL REFERENCES tenants(id),
    site_id     BIGINT NOT NULL REFERENCES sites(id),
    name        TEXT NOT NULL,
    created_ms  BIGINT NOT NULL,
    UNIQUE (site_id, name)
);

CREATE TABLE devices (
    id          INTEGER PRIMARY KEY,
    tenant_id   BIGINT NOT NULL REFERENCES tenants(id),
    room_id     BIGINT NOT NULL REFERENCES rooms(id),
    name        TEXT NOT NULL,
    created_ms  BIGINT NOT NULL,
    UNIQUE (tenant_id, name)
);

CREATE TABLE operators (
    id          INTEGER PRIMARY KEY,
    tenant_id   BIGINT NOT NULL REFERENCES tenants(id),
    name        TEXT NOT NULL,
    created_ms  BIGINT NOT NULL,
    UNIQUE (tenant_id, name)
);

-- Tokens are kept only as salted SHA-256 hashes of their secret part.
CREATE TABLE tokens (
    id            INTEGER PRIMARY KEY,
    tenant_id     BIGINT NOT NULL REFERENCES tenants(id),
    lookup        TEXT NOT NULL UNIQUE,
    subject_kind  TEXT NOT NULL CHECK (subject_kind IN ('device', 'operator')),
    subject_id    BIGINT NOT NULL,
    salt          BLOB NOT NULL,
    secret_hash   BLOB NOT NULL,
    scopes        TEXT NOT NULL,
    created_ms    BIGINT NOT NULL,
    expires_ms    BIGINT NOT NULL,
    revoked_ms    BIGINT
);

CREATE TABLE scans (
    id               INTEGER PRIMARY KEY,
    tenant_id        BIGINT NOT NULL REFERENCES tenants(id),
    room_id          BIGINT NOT NULL REFERENCES rooms(id),
    device_id        BIGINT NOT NULL REFERENCES devices(id),
    idempotency_key  TEXT NOT NULL,
    sensor_json      TEXT NOT NULL,
    state            TEXT NOT NULL,
    progress         REAL NOT NULL DEFAULT 0,
    expected_frames  BIGINT,
    digest           TEXT,
    created_ms       BIGINT NOT NULL,
    updated_ms       BIGINT NOT NULL,
    UNIQUE (device_id, idempotency_key)
);
CREATE INDEX scans_tenant ON scans (tenant_id, id);

CREATE TABLE frames (
    scan_id      BIGINT NOT NULL REFERENCES scans(id),
    frame_index  BIGINT NOT NULL,
    tenant_id    BIGINT NOT NULL REFERENCES tenants(id),
    time_s       REAL NOT NULL,
    pose_json    TEXT,
    object_key   TEXT NOT NULL,
    size_bytes   BIGINT NOT NULL,
    checksum     TEXT NOT NULL,
    codec        TEXT NOT NULL,
    created_ms   BIGINT NOT NULL,
    PRIMARY KEY (scan_id, frame_index)
);

CREATE TABLE jobs (
    id                INTEGER PRIMARY KEY,
    tenant_id         BIGINT NOT NULL REFERENCES tenants(id),
    scan_id           BIGINT REFERENCES scans(id),
    stage             TEXT NOT NULL,
    state             TEXT NOT NULL CHECK (state IN ('queued', 'running', 'succeeded', 'dead')),
    payload           TEXT NOT NULL,
    dedupe_key        TEXT,
    attempt           BIGINT NOT NULL DEFAULT 0,
    max_attempts      BIGINT NOT NULL,
    run_at_ms         BIGINT NOT NULL,
    lease_owner       TEXT,
    lease_expires_ms  BIGINT,
    last_error        TEXT,
    created_ms        BIGINT NOT NULL,
    updated_ms        BIGINT NOT NULL,
    finished_ms       BIGINT
);
-- One live job per dedupe key: a stage is enqueued once per scan.
CREATE UNIQUE INDEX jobs_dedupe_live ON jobs (dedupe_key)
    WHERE dedupe_key IS NOT NULL AND state IN ('queued', 'running');
CREATE INDEX jobs_ready ON jobs (stage, run_at_ms, id) WHERE state = 'queued';
CREATE INDEX jobs_leases ON jobs (lease_expires_ms) WHERE state = 'running';
CREATE INDEX jobs_tenant ON jobs (tenant_id, id);

CREATE TABLE results (
    scan_id          BIGINT PRIMARY KEY REFERENCES scans(id),
    tenant_id        BIGINT NOT NULL REFERENCES tenants(id),
    job_id           BIGINT REFERENCES jobs(id),
    detections_json  TEXT NOT NULL,
    figures_json     TEXT NOT NULL,
    created_ms       BIGINT NOT NULL
);

CREATE TABLE meshes (
    id              INTEGER PRIMARY KEY,
    tenant_id       BIGINT NOT NULL REFERENCES tenants(id),
    scan_id         BIGINT NOT NULL REFERENCES scans(id),
    kind            TEXT NOT NULL,
    format          TEXT NOT NULL,
    size_bytes      BIGINT NOT NULL,
    raw_size_bytes  BIGINT NOT NULL,
    data            BLOB NOT NULL,
    created_ms      BIGINT NOT NULL,
    UNIQUE (scan_id, kind)
);

CREATE TABLE audit_log (
    tenant_id  BIGINT NOT NULL REFERENCES tenants(id),
    seq        BIGINT NOT NULL,
    actor      TEXT NOT NULL,
    action     TEXT NOT NULL,
    target     TEXT NOT NULL,
    detail     TEXT NOT NULL,
    at_ms      BIGINT NOT NULL,
    prev_hash  TEXT NOT NULL,
    hash       TEXT NOT NULL,
    PRIMARY KEY (tenant_id, seq)
);

-- The audit log is append-only: the database itself refuses updates and deletes.
CREATE TRIGGER audit_log_no_update BEFORE UPDATE ON audit_log
BEGIN
    SELECT RAISE(ABORT, 'audit_log is append-only: UPDATE refused');
END;
CREATE TRIGGER audit_log_no_delete BEFORE DELETE ON audit_log
BEGIN
    SELECT RAISE(ABORT, 'audit_log is append-only: DELETE refused');
END;
