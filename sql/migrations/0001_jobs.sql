-- Durable jobs for the HTTP service: the queue the worker claims from, the progress events
-- streamed over SSE, trained models and which one the proxy uses. Applied by `rlqopt migrate`
-- (and at `rlqopt serve` / `rlqopt worker` start-up), once, in a transaction, in the
-- `rlqopt` schema that the migration runner creates (so the tables stay out of the data catalog).

CREATE TABLE rlqopt.jobs (
    id               uuid PRIMARY KEY,
    kind             text NOT NULL CHECK (kind IN ('cleaning', 'training')),
    status           text NOT NULL DEFAULT 'queued'
                     CHECK (status IN ('queued', 'running', 'succeeded', 'failed', 'cancelled')),
    payload          jsonb NOT NULL,
    progress         jsonb NOT NULL DEFAULT '{}'::jsonb,
    -- What a re-run after a crash needs to resume without redoing committed work (phase + data).
    checkpoint       jsonb,
    result           jsonb,
    error            text,
    attempts         integer NOT NULL DEFAULT 0,
    max_attempts     integer NOT NULL CHECK (max_attempts >= 1),
    cancel_requested boolean NOT NULL DEFAULT false,
    worker_id        text,
    created_at       timestamptz NOT NULL DEFAULT now(),
    started_at       timestamptz,
    heartbeat_at     timestamptz,
    finished_at      timestamptz,
    acknowledged_at  timestamptz
);

CREATE INDEX jobs_queued_idx ON rlqopt.jobs (created_at) WHERE status = 'queued';
CREATE INDEX jobs_running_idx ON rlqopt.jobs (heartbeat_at) WHERE status = 'running';

CREATE TABLE rlqopt.job_events (
    seq     bigserial PRIMARY KEY,
    job_id  uuid NOT NULL REFERENCES rlqopt.jobs (id) ON DELETE CASCADE,
    at      timestamptz NOT NULL DEFAULT now(),
    kind    text NOT NULL,
    data    jsonb NOT NULL DEFAULT '{}'::jsonb
);

CREATE INDEX job_events_job_idx ON rlqopt.job_events (job_id, seq);

CREATE TABLE rlqopt.models (
    id          uuid PRIMARY KEY,
    job_id      uuid REFERENCES rlqopt.jobs (id) ON DELETE SET NULL,
    workload    text NOT NULL,
    split       text NOT NULL,
    objective   text NOT NULL,
    path        text NOT NULL,
    metrics     jsonb NOT NULL DEFAULT '{}'::jsonb,
    created_at  timestamptz NOT NULL DEFAULT now()
);

-- At most one row: the model the proxy plans with.
CREATE TABLE rlqopt.active_model (
    singleton    boolean PRIMARY KEY DEFAULT true CHECK (singleton),
    model_id     uuid NOT NULL REFERENCES rlqopt.models (id) ON DELETE CASCADE,
    activated_at timestamptz NOT NULL DEFAULT now()
);
