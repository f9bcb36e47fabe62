"""`rlqopt serve` on an embedded DuckDB file: API, in-process worker and proxy start together, and every
curl line it prints at start-up works as printed (run by bash, against the live server).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import duckdb
import psycopg
import pytest

from rlqopt.connectors.pg_databases import scratch_database
from rlqopt.connectors.settings import REPO_ROOT

TOKEN = "serve-test-token"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


PARTS = 500
WRONG = [i for i in range(1, PARTS + 1) if i % 23 == 0]  # the parts whose manufacturer is wrong, one per brand


def _demo_db(path: Path) -> None:
    """A tiny TPC-H-shaped database with the tables the printed examples name.

    The printed cleaning example asks `part` for the FD p_brand => p_mfgr, which TPC-H's generator makes hold
    (brand `Brand#MN` is made by manufacturer `Manufacturer#M`); here it is broken in every 23rd part, which
    gets the next manufacturer: one wrong part in each of 21 brands, scattered errors that the brand's other
    parts outvote (errors concentrated in one group would leave it undecided: cleaning/confidence.py).
    """
    con = duckdb.connect(str(path))
    con.execute("CREATE TABLE customer AS SELECT i AS c_custkey FROM range(1, 201) t(i)")
    con.execute("CREATE TABLE part (p_partkey INTEGER, p_mfgr VARCHAR, p_brand VARCHAR)")
    con.execute(
        "INSERT INTO part SELECT i, 'Manufacturer#' || CASE WHEN i % 23 = 0 THEN 1 + (1 + i % 5) % 5 "
        "ELSE 1 + i % 5 END, 'Brand#' || (1 + i % 5) || (1 + (i // 5) % 5) FROM range(1, $n + 1) t(i)",
        {"n": PARTS},
    )
    con.execute("CREATE TABLE orders (o_orderkey INTEGER, o_custkey INTEGER)")
    con.execute("INSERT INTO orders SELECT i, 1 + i % 200 FROM range(1, 1001) t(i)")
    con.execute("CREATE TABLE lineitem (l_orderkey INTEGER, l_quantity INTEGER)")
    con.execute("INSERT INTO lineitem SELECT 1 + i % 1000, i % 50 FROM range(1, 4001) t(i)")
    con.close()


@contextmanager
def _serving(
    jobs_dsn: str, tmp_path: Path, options: list[str], env: dict[str, str]
) -> Iterator[tuple[subprocess.Popen[str], Path, int]]:
    """`rlqopt serve` on a fresh demo database, once uvicorn reports start-up; stopped (Ctrl-C, then kill) after."""
    database = tmp_path / "demo.duckdb"
    _demo_db(database)
    port = _free_port()
    log = tmp_path / "serve.log"
    args = [sys.executable, "-m", "rlqopt.server.cli", "serve", "--backend", "duckdb", "--database", str(database)]
    args += ["--jobs-dsn", jobs_dsn, "--port", str(port), *options]
    with log.open("w") as fh:
        proc = subprocess.Popen(
            args, cwd=REPO_ROOT, stdout=fh, stderr=subprocess.STDOUT, text=True, env={**env, "COLUMNS": "400"}
        )
    try:
        deadline = time.monotonic() + 600  # a hang guard, not a speed test: start-up takes minutes on a loaded machine
        while "Uvicorn running" not in log.read_text() and "Application startup complete" not in log.read_text():
            assert proc.poll() is None, log.read_text()
            assert time.monotonic() < deadline, log.read_text()
            time.sleep(0.2)
        yield proc, log, port
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


@pytest.fixture
def jobs_dsn(pg_server_dsn: str) -> Iterator[str]:
    """A job queue of serve's own: the session database may hold jobs that other tests left queued, which
    serve's worker would claim against a database that lacks their tables."""
    with scratch_database(pg_server_dsn, "serve") as dsn:
        yield dsn


@pytest.fixture
def served(jobs_dsn: str, tmp_path: Path) -> Iterator[tuple[subprocess.Popen[str], list[str], Path]]:
    if shutil.which("curl") is None:
        pytest.skip("curl is not installed: the printed examples cannot be run")
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "RLQOPT_JOBS_HEARTBEAT_S": "0.2", "RLQOPT_API_TOKEN": TOKEN}
    with _serving(jobs_dsn, tmp_path, ["--proxy-port", "0"], env) as (proc, log, _):
        curls = [line.strip() for line in log.read_text().splitlines() if line.strip().startswith("curl ")]
        yield proc, curls, log


def _run(line: str) -> str:
    env = {**os.environ, "RLQOPT_API_TOKEN": TOKEN}  # the printed lines name the variable, not the secret
    done = subprocess.run(["bash", "-c", line], capture_output=True, text=True, timeout=60, env=env)
    assert done.returncode == 0, (line, done.stderr)
    return done.stdout


def _one(curls: list[str], *, ends: str, has: str = "") -> str:
    """The single printed example whose command ends with `ends` (and contains `has`)."""
    matches = [c for c in curls if c.rstrip("'").endswith(ends) and has in c]
    assert len(matches) == 1, (ends, has, curls)
    return matches[0]


def test_serve_starts_everything_and_its_printed_examples_work(
    served: tuple[subprocess.Popen[str], list[str], Path],
) -> None:
    _, curls, log = served
    assert len(curls) == 14
    assert all(
        '"Authorization: Bearer $RLQOPT_API_TOKEN"' in c for c in curls if not c.endswith(("/healthz", "/openapi.json"))
    )
    assert TOKEN not in log.read_text()  # a configured token is a secret: never echoed

    assert json.loads(_run(_one(curls, ends="/healthz")))["engine"] == "duckdb"
    assert "/v1/optimize" in json.loads(_run(_one(curls, ends="/openapi.json")))["paths"]
    optimized = json.loads(_run(_one(curls, ends="}", has="/v1/optimize")))
    assert optimized["changed"] is True and [a["enumerator"] for a in optimized["compare"]] == ["goo", "left_deep"]
    explained = json.loads(_run(_one(curls, ends="}", has="/v1/explain")))
    assert explained["rewrite"]["forced_join_order"] is True
    assert isinstance(json.loads(_run(_one(curls, ends="/v1/models"))), list)
    # MODEL_ID is a placeholder: as printed, it is a bad path parameter and says so.
    assert json.loads(_run(_one(curls, ends="/activate")))["errors"][0]["field"] == "path.model_id"

    submitted = _run(_one(curls, ends="}", has="/v1/cleaning/jobs"))
    assert submitted.startswith("HTTP/1.1 202")
    location = re.search(r"(?im)^location: (\S+)", submitted)
    assert location is not None
    job_id = location.group(1).rsplit("/", 1)[1]
    with_id = [c.replace("JOB_ID", job_id) for c in curls]
    status_line = _one(with_id, ends=f"/v1/cleaning/jobs/{job_id}")
    deadline = time.monotonic() + 600  # a hang guard: the job runs on a worker that a loaded machine slows
    while (status := json.loads(_run(status_line)))["status"] in ("queued", "running"):
        assert time.monotonic() < deadline, log.read_text()[-3000:]
        time.sleep(0.3)
    assert status["status"] == "succeeded", status
    rule = "p_brand ⇒ p_mfgr"
    assert status["engine_scores_before"] == {rule: pytest.approx(1 - len(WRONG) / PARTS)}, status
    assert status["engine_scores_after"][rule] > status["engine_scores_before"][rule], status
    events = _run(_one(with_id, ends="/events"))
    assert "event: progress" in events and "event: succeeded" in events.rstrip().split("\n\n")[-1]
    program = json.loads(_run(_one(with_id, ends="/program")))
    assert program["applied"] is True and program["dialect"] == "duckdb" and isinstance(program["sql"], list)
    assert json.loads(_run(_one(with_id, ends="/cancel")))["status"] == 409  # it already finished
    assert json.loads(_run(_one(with_id, ends="/acknowledge")))["acknowledged_at"]
    assert json.loads(_run(_one(curls, ends="}", has="/v1/models")))["status"] == "queued"

    # The printed psql line carries the password generated for this run (no logins are configured here).
    psql = re.search(r"PGPASSWORD=(\S+) psql -h 127\.0\.0\.1 -p (\d+) -U (\S+)", log.read_text())
    assert psql is not None, log.read_text()
    password, port, user = psql.group(1), int(psql.group(2)), psql.group(3)
    with pytest.raises(psycopg.OperationalError, match="no password supplied"):
        psycopg.connect(host="127.0.0.1", port=port, user=user, connect_timeout=10).close()
    with psycopg.connect(host="127.0.0.1", port=port, user=user, password=password, autocommit=True) as conn:
        wrong = "SELECT p_partkey FROM {} WHERE substr(p_mfgr, 14) <> substr(p_brand, 7, 1) ORDER BY 1"
        source = [r[0] for r in conn.execute(wrong.format("part")).fetchall()]
        left = [r[0] for r in conn.execute(wrong.format(status["output_table"])).fetchall()]
        changed = conn.execute(
            f"SELECT s.p_partkey FROM part s JOIN {status['output_table']} o USING (p_partkey) "
            "WHERE s.p_mfgr IS DISTINCT FROM o.p_mfgr OR s.p_brand IS DISTINCT FROM o.p_brand ORDER BY 1"
        ).fetchall()
    # the source is untouched; the job wrote a copy in which it changed cells, each one a wrong manufacturer
    assert source == WRONG and changed, status
    assert {r[0] for r in changed} <= set(WRONG) and len(left) < len(WRONG), (changed, left)
    metrics = _run(_one(curls, ends="/metrics"))
    assert "rlqopt_proxy_queries_total" in metrics
    assert 'rlqopt_http_requests_total{method="POST",route="/v1/optimize",status="200"} 1' in metrics

    proc = served[0]
    proc.send_signal(signal.SIGINT)  # Ctrl-C: a clean exit, no traceback
    assert proc.wait(timeout=30) == 0, log.read_text()[-3000:]
    assert "Traceback" not in log.read_text(), log.read_text()[-3000:]


def test_serve_without_a_token_generates_one_and_prints_it(jobs_dsn: str, tmp_path: Path) -> None:
    """What `make demo` relies on: no configuration, a random token, printed once, that works."""
    env = {k: v for k, v in os.environ.items() if k != "RLQOPT_API_TOKEN"}
    with _serving(jobs_dsn, tmp_path, ["--no-worker", "--no-proxy"], env) as (_, log, port):
        found = re.search(r"token: (\S+)", log.read_text())
        assert found is not None and len(found.group(1)) >= 24
        ok = subprocess.run(
            ["curl", "-s", "-o", "/dev/null", "-w", "%{http_code}", "-H", f"Authorization: Bearer {found.group(1)}",
             f"http://127.0.0.1:{port}/v1/models"],
            capture_output=True, text=True, timeout=30,
        )  # fmt: skip
        assert ok.stdout == "200"
        assert "rlqopt proxy on" not in log.read_text()
