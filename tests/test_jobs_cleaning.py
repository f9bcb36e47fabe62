"""The cleaning job handler's crash-recovery paths, and the same handler on DuckDB (what `rlqopt serve` runs).

A worker can die after checkpointing its compiled statements but before or after their transaction
commits. A re-run must then report the committed work, or apply the same statements once, and never
search again.
"""

from __future__ import annotations

import uuid
from collections.abc import Iterator
from typing import Any

import psycopg
import pytest

from rlqopt.cleaning import clean_table, parse_spec
from rlqopt.connectors import quote_ident
from rlqopt.connectors.base import Connector
from rlqopt.connectors.duckdb import DuckDBConnector
from rlqopt.connectors.pg_databases import scratch_database
from rlqopt.connectors.postgres import PostgresConnector
from rlqopt.server.jobs.cleaning_job import apply_statements, reserved_names, run_cleaning
from rlqopt.server.jobs.migrate import migrate
from rlqopt.server.jobs.store import Job, JobStore
from rlqopt.server.jobs.worker import JobContext, JobFailed, Worker
from tests.test_cleaning_confidence import false_rule_table
from tests.test_cleaning_valuemodel import _ogdenville

ROWS = [("a", "c1", "k1"), ("b", "c1", "k1"), ("c", "c1", "k2"), ("d", "c2", "k3"), ("e", "c2", "k3")]
SPEC = {"constraints": [{"fd": "city ⇒ county"}]}


@pytest.fixture(scope="module")
def store(pg_server_dsn: str) -> Iterator[JobStore]:
    """A job queue of this module's own: `_claimed` takes the oldest queued job, which in the session's shared
    database may be another module's (one an API test submitted with no worker running)."""
    with scratch_database(pg_server_dsn, "jobs_cleaning") as dsn:
        migrate(dsn)
        s = JobStore(dsn)
        yield s
        s.close()


def _people(conn: Connector, table: str) -> None:
    conn.execute(f"DROP TABLE IF EXISTS {quote_ident(table)}")
    conn.execute(f"CREATE TABLE {quote_ident(table)} (name text, city text, county text)")
    conn.execute(
        f"INSERT INTO {quote_ident(table)} VALUES " + ", ".join(["(%s, %s, %s)"] * len(ROWS)),
        [v for row in ROWS for v in row],
    )


def _claimed(
    store: JobStore, table: str, mode: str = "new_table", spec: dict[str, Any] = SPEC, k: int | None = 2
) -> Job:
    job_id = uuid.uuid4()
    output, backup = reserved_names(table, job_id, None)
    payload = {
        "table": table,
        "spec": spec,
        "k": k,
        "gamma": None,
        "block_by": None,
        "output": {"mode": mode, "table": None},
        "output_table": output,
        "backup_table": backup,
    }
    store.enqueue("cleaning", payload, max_attempts=2, job_id=job_id)
    job = store.claim("test-worker", ["cleaning"])
    assert job is not None and job.id == job_id
    return job


def _counties(conn: Connector, table: str) -> list[str]:
    return [r[0] for r in conn.fetch(f"SELECT county FROM {quote_ident(table)} ORDER BY name").rows]


def _with_checkpoint(store: JobStore, job: Job, statements: list[str]) -> Job:
    result = {
        "text": "x",
        "program": {"steps": []},
        "sql": statements[1:],
        "statements": statements,
        "quality_before": 0.8,
        "quality_after": 1.0,
        "dialect": "postgres",
    }
    store.save_checkpoint(job.id, "test-worker", {"phase": "applying", "result": result})
    reloaded = store.get(job.id)
    assert reloaded is not None
    return reloaded


def test_crash_before_commit_reapplies_the_checkpointed_statements(store: JobStore, pg: PostgresConnector) -> None:
    _people(pg, "people_a")
    job = _claimed(store, "people_a")
    out = job.payload["output_table"]
    update = f"UPDATE {quote_ident(out)} SET county = 'k1' WHERE city = 'c1'"
    job = _with_checkpoint(store, job, apply_statements(job.payload, [update]))
    assert out not in pg.tables()  # the crashed attempt's transaction never committed
    result = run_cleaning(job, JobContext(store, job, "test-worker"), pg)
    assert result["applied"] is True
    assert result["engine_scores_before"] == {"city ⇒ county": pytest.approx(0.8)}
    assert result["engine_scores_after"] == {"city ⇒ county": 1.0}
    assert _counties(pg, out) == ["k1", "k1", "k1", "k3", "k3"]
    assert [e.data.get("resumed") for e in store.events_after(job.id) if e.kind == "phase"] == [True]


def test_crash_after_commit_does_not_apply_twice(store: JobStore, pg: PostgresConnector) -> None:
    _people(pg, "people_b")
    job = _claimed(store, "people_b", mode="in_place")
    update = "UPDATE people_b SET name = name || '!'"  # not idempotent: a second run would show
    statements = apply_statements(job.payload, [update])
    job = _with_checkpoint(store, job, statements)
    pg.execute_atomic(statements)  # the crashed attempt did commit
    result = run_cleaning(job, JobContext(store, job, "test-worker"), pg)
    assert result["applied"] is True
    assert [r[0] for r in pg.fetch("SELECT name FROM people_b ORDER BY name").rows] == ["a!", "b!", "c!", "d!", "e!"]
    assert [e.data["phase"] for e in store.events_after(job.id) if e.kind == "phase"] == ["recovered"]


def test_failed_apply_leaves_nothing_behind(store: JobStore, pg: PostgresConnector) -> None:
    _people(pg, "people_c")
    before = pg.fetch("SELECT * FROM people_c ORDER BY name").rows
    job = _claimed(store, "people_c", mode="in_place")
    statements = apply_statements(job.payload, ["UPDATE people_c SET county = 'zz'", "UPDATE people_c SET nope = 1"])
    job = _with_checkpoint(store, job, statements)
    with pytest.raises(Exception, match="nope"):
        run_cleaning(job, JobContext(store, job, "test-worker"), pg)
    assert pg.fetch("SELECT * FROM people_c ORDER BY name").rows == before
    assert job.payload["backup_table"] not in pg.tables()


def test_the_same_handler_cleans_a_duckdb_table(store: JobStore) -> None:
    """Jobs in Postgres, data in embedded DuckDB: the `rlqopt serve` set-up, with an in-process worker."""
    duck = DuckDBConnector(":memory:")
    try:
        _people(duck, "people_d")
        with psycopg.connect(store.dsn, autocommit=True) as conn:  # leave only this job (the crash tests' are running)
            conn.execute("UPDATE rlqopt.jobs SET status = 'failed' WHERE status IN ('queued', 'running')")
        job_id = uuid.uuid4()
        output, backup = reserved_names("people_d", job_id, None)
        payload = {
            "table": "people_d",
            "spec": SPEC,
            "k": 2,
            "gamma": None,
            "block_by": None,
            "output": {"mode": "new_table", "table": None},
            "output_table": output,
            "backup_table": backup,
        }
        store.enqueue("cleaning", payload, max_attempts=1, job_id=job_id)
        worker = Worker(store, {"cleaning": lambda j, c: run_cleaning(j, c, duck)}, heartbeat_s=0.2, stale_after_s=5)
        assert worker.run_once()
        job = store.get(job_id)
        assert job is not None and job.status == "succeeded", job and job.error
        assert job.result is not None and job.result["dialect"] == "duckdb"
        assert _counties(duck, output) == ["k1", "k1", "k1", "k3", "k3"]
        assert _counties(duck, "people_d") == ["k1", "k1", "k2", "k3", "k3"]
    finally:
        duck.close()


def test_a_soft_rule_is_an_event_and_part_of_the_result(store: JobStore) -> None:
    _, dirty = false_rule_table()
    duck = DuckDBConnector(":memory:")
    try:
        duck.load_df("soft_rules", dirty)
        job = _claimed(store, "soft_rules", spec={"constraints": [{"fd": "A ⇒ B"}, {"fd": "C ⇒ D"}]})
        result = run_cleaning(job, JobContext(store, job, "test-worker"), duck)
    finally:
        duck.close()
    events = [e.data for e in store.events_after(job.id) if e.kind == "soft_rule"]
    assert [(e["rule"], e["dropped"]) for e in events] == [("C ⇒ D", True)]
    assert result["soft_rules"] == [events[0]["message"]]
    assert events[0]["message"].startswith("rule C ⇒ D holds on ")


def test_a_labelled_job_keeps_the_program_the_labels_support_and_resumes_with_it(store: JobStore) -> None:
    """As `rlqopt clean` does (`labelled_search`): here the calibration drops county ⇒ city, and the program
    searched without labels is better on the labelled cells, so the job keeps that one, says so in its result,
    records the choice in its checkpoint, and a resumed apply measures the terms of the spec it chose."""
    df = _ogdenville()
    spec = {"constraints": [{"fd": "city ⇒ county"}, {"fd": "county ⇒ city"}],
            "confidence": {"soft_below": 0, "drop_below": 0}}  # fmt: skip
    labels = [{"row": 3, "city": "springfield", "county": "north"}]
    labels += [{"row": r, "city": "capital city", "county": "west"} for r in range(130, 135)]
    duck = DuckDBConnector(":memory:")
    try:
        duck.load_df("labelled", df)
        expected = clean_table(duck, "labelled", parse_spec({**spec, "labels": labels}), apply=False)
        job = _claimed(store, "labelled", spec={**spec, "labels": labels}, k=None)
        result = run_cleaning(job, JobContext(store, job, "test-worker"), duck)
        assert result["text"] == str(expected.program)
        assert result["calibration"] == list(expected.calibration)
        assert any("dropped" in line for line in result["calibration"])
        assert "the program without labels is kept" in result["calibration"][-1]
        assert result["searches"] == 2 and result["evaluations"] == sum(r.evaluations for r in expected.searches)
        searching = [e.data for e in store.events_after(job.id) if e.kind == "phase" and e.data["phase"] == "searching"]
        assert [e["search"] for e in searching] == [1, 2]
        assert set(result["engine_scores_before"]) == {"city ⇒ county", "county ⇒ city"}  # the plain spec's terms
        reloaded = store.get(job.id)
        assert reloaded is not None and reloaded.checkpoint is not None
        assert reloaded.checkpoint["calibrated"] is False
        resumed = run_cleaning(reloaded, JobContext(store, reloaded, "test-worker"), duck)
        assert resumed["engine_scores_before"] == result["engine_scores_before"]
        assert resumed["engine_scores_after"] == result["engine_scores_after"]
    finally:
        duck.close()


def test_a_label_naming_no_row_fails_the_job_with_the_label(store: JobStore) -> None:
    duck = DuckDBConnector(":memory:")
    try:
        _people(duck, "people_l")
        job = _claimed(store, "people_l", spec={**SPEC, "labels": [{"row": 99, "county": "k1"}]})
        with pytest.raises(JobFailed, match=r"spec does not fit the table as read: labels\[0\]: no row with row '99'"):
            run_cleaning(job, JobContext(store, job, "test-worker"), duck)
        assert job.payload["output_table"] not in duck.tables()
    finally:
        duck.close()
