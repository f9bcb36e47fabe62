"""build_proxy, shared by `rlqopt proxy` and `rlqopt serve`: bad settings are named; a built proxy relays, rewrites."""

from __future__ import annotations

import logging
import subprocess
import sys
from pathlib import Path

import psycopg
import pytest
from psycopg.conninfo import conninfo_to_dict, make_conninfo

from rlqopt.server.proxy import ProxyMetrics, running_in_thread
from rlqopt.server.proxy.build import build_proxy


def test_bad_backend_is_named() -> None:
    with pytest.raises(ValueError, match="'mysql'"):
        build_proxy(backend="mysql", upstream_dsn="host=127.0.0.1", listen_host="127.0.0.1", listen_port=0)


def test_missing_duckdb_file_is_named(tmp_path: Path) -> None:
    missing = tmp_path / "nope.duckdb"
    with pytest.raises(ValueError, match=r"nope\.duckdb"):
        build_proxy(backend="duckdb", upstream_dsn="", listen_host="127.0.0.1", listen_port=0, duckdb_path=missing)


def test_upstream_comes_from_the_dsn() -> None:
    server = build_proxy(
        backend="postgres", upstream_dsn="host=db.internal port=6543 user=u", listen_host="0.0.0.0", listen_port=7000
    )
    assert (server.config.upstream_host, server.config.upstream_port) == ("db.internal", 6543)
    assert (server.config.listen_host, server.config.listen_port) == ("0.0.0.0", 7000)
    assert server.config.duckdb_path is None and server.config.intercept


def test_built_proxy_relays_and_rewrites(pg_dsn: str) -> None:
    metrics = ProxyMetrics()
    server = build_proxy(
        backend="postgres", upstream_dsn=pg_dsn, listen_host="127.0.0.1", listen_port=0, metrics=metrics, guard=False
    )
    with running_in_thread(server):
        info = conninfo_to_dict(pg_dsn)
        info["port"] = server.port
        with psycopg.connect(make_conninfo(**info), autocommit=True) as conn:  # type: ignore[arg-type]
            conn.execute("CREATE TABLE IF NOT EXISTS b1 (k int)")
            conn.execute("CREATE TABLE IF NOT EXISTS b2 (k int)")
            conn.execute("CREATE TABLE IF NOT EXISTS b3 (k int)")
            conn.execute("INSERT INTO b1 SELECT 1; INSERT INTO b2 SELECT 1; INSERT INTO b3 SELECT 1")
            conn.execute("ANALYZE b1; ANALYZE b2; ANALYZE b3")
            row = conn.execute("SELECT count(*) FROM b1, b2, b3 WHERE b1.k = b2.k AND b2.k = b3.k").fetchone()
    assert row == (1,)
    assert metrics.rewritten == 1  # the shared builder wires the optimizer in, not just the relay


def test_without_the_c_relay_extension_the_proxy_relays_in_python(
    pg_dsn: str, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    """An install without a compiler (or off Linux) has no `_relay`: the proxy says so once and relays in Python."""
    from rlqopt.server.proxy import offload

    monkeypatch.setattr(offload, "UNAVAILABLE", "the C relay extension is not built (simulated)")
    caplog.set_level(logging.WARNING, logger="rlqopt.proxy")
    metrics = ProxyMetrics()
    server = build_proxy(backend="postgres", upstream_dsn=pg_dsn, listen_host="127.0.0.1", listen_port=0,
                         metrics=metrics, c_relay=True)  # fmt: skip
    with running_in_thread(server):
        info = conninfo_to_dict(pg_dsn)
        info["port"] = server.port
        with psycopg.connect(make_conninfo(**info), autocommit=True) as conn:  # type: ignore[arg-type]
            assert [conn.execute("SELECT %s::int", [k]).fetchone() for k in range(3)] == [(0,), (1,), (2,)]
    assert "c_relay_attached" not in metrics.snapshot()
    assert sum("not built (simulated)" in r.getMessage() for r in caplog.records) == 1


def test_without_the_built_extension_the_relay_module_imports_and_says_why() -> None:
    """The real import failure, not a patched flag: a fresh interpreter where `_relay` cannot be imported (as in a
    wheel built without a compiler; .ci/wheel_smoke.sh builds one) still imports the proxy, with the reason."""
    code = (
        "import sys; sys.modules['rlqopt.server.proxy._relay'] = None\n"
        "from rlqopt.server.proxy import build, offload\n"
        "print(offload.UNAVAILABLE)\n"
    )
    root = Path(__file__).resolve().parents[1]  # this checkout's rlqopt, whatever the working directory
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=root, timeout=120
    ).stdout
    assert out.startswith("the C relay extension is not built (") and "rlqopt.server.proxy._relay" in out
