-- The user's own workloads and what serving learns from them:
-- * workloads / workload_queries: query sets imported from files (`rlqopt workload import`) or captured by the
--   proxy, each stored with a fingerprint of the schema it was taken on, so training can refuse a database whose
--   tables changed shape;
-- * captured_executions: what the proxy measured (sampled, bounded): template, parameters, arm, latency, rows;
-- * guard_arms: the serving guard's per-template latency statistics, so its choices survive restarts.

CREATE TABLE rlqopt.workloads (
    name               text PRIMARY KEY CHECK (name ~ '^[A-Za-z0-9][A-Za-z0-9_.-]{0,62}$'),
    source             text NOT NULL CHECK (source IN ('import', 'capture')),
    dialect            text NOT NULL CHECK (dialect IN ('postgres', 'duckdb')),
    -- Where it was taken: a PostgreSQL database name or a DuckDB file; never a DSN (no credentials here).
    database           text NOT NULL,
    schema_fingerprint text NOT NULL,
    created_at         timestamptz NOT NULL DEFAULT now(),
    updated_at         timestamptz NOT NULL DEFAULT now()
);

CREATE TABLE rlqopt.workload_queries (
    workload  text NOT NULL REFERENCES rlqopt.workloads (name) ON DELETE CASCADE ON UPDATE CASCADE,
    name      text NOT NULL,
    position  integer NOT NULL,
    sql       text NOT NULL,
    template  text NOT NULL,
    PRIMARY KEY (workload, name)
);

CREATE INDEX workload_queries_template_idx ON rlqopt.workload_queries (workload, template);

CREATE TABLE rlqopt.captured_executions (
    id          bigserial PRIMARY KEY,
    database    text NOT NULL,
    template    text NOT NULL,
    sql         text NOT NULL,
    params      jsonb,
    arm         text NOT NULL,
    latency_s   double precision,
    rows        bigint,
    timed_out   boolean NOT NULL DEFAULT false,
    captured_at timestamptz NOT NULL DEFAULT now()
);

CREATE INDEX captured_executions_template_idx ON rlqopt.captured_executions (database, template, id);

CREATE TABLE rlqopt.guard_arms (
    database   text NOT NULL,
    template   text NOT NULL,
    arm        text NOT NULL,
    runs       integer NOT NULL DEFAULT 0,
    log_sum    double precision NOT NULL DEFAULT 0,
    log_sq_sum double precision NOT NULL DEFAULT 0,
    timeouts   integer NOT NULL DEFAULT 0,
    banned     boolean NOT NULL DEFAULT false,
    updated_at timestamptz NOT NULL DEFAULT now(),
    PRIMARY KEY (database, template, arm)
);
