"""The embedded DuckDB backend against the anchors that also serve DuckDB over the PostgreSQL wire.

Part 1 runs the client matrix (`bench/client_matrix.py`, the cells of `tests/test_clients.py`)
against each server: rlqopt's proxy (`rlqopt proxy --backend duckdb`, a separate process with a
SCRAM login, as deployed), buenavista and riffq (each from PyPI into its own virtual environment
under the data directory's anchors/, made here; an anchor that does not install is reported as such). Each server
gets a fresh copy of the matrix's small TPC-H-like file.

Part 2 measures, on TPC-H at `--sf`, each server against the in-process DuckDB Python API on the
same file: SELECT-only throughput with `--clients` concurrent clients (pgbench with a one-line
script of random customer point selects against a server; the same number of Python threads,
each with its own cursor, in process), and the latency of Q1, Q5 and Q9 (validation parameters,
each run once to warm up and then `--repeat` times). Rounds interleave the targets, in a rotated
order each round, so load from elsewhere hits all alike; every figure is a ratio to the in-process
figure of the same round.

The file is written in DuckDB's v1.0.0 storage format: buenavista 0.5.0 needs the DuckDB 1.x Python
API (it calls `fetch_record_batch`, gone in 2.0), and DuckDB 1.x cannot read a 2.0-format file. Every
target reads that same file.

    .venv/bin/python -m rlqopt.bench.duckdb_backend              # sf 1, 8 clients, 3 rounds of 10 s
    .venv/bin/python -m rlqopt.bench.duckdb_backend --sf 0.1 --seconds 3 --rounds 1   # a quick look

Writes docs/results/duckdb-backend.md, duckdb-backend.csv (the matrix), duckdb-backend-speed.csv and
duckdb-backend.png.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import os
import re
import shutil
import socket
import statistics
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import duckdb
import numpy as np
import psycopg
from rich.console import Console
from rich.table import Table

from rlqopt.bench.client_matrix import CLIENTS, Cell, Target, Workdir, checks_of, cpu_probe, load_duckdb, run_matrix
from rlqopt.bench.results import RESULTS, save_figure, stamp
from rlqopt.connectors.settings import get_settings
from rlqopt.workloads.tpch.queries import validation_queries

REPO = Path(__file__).resolve().parent.parent
DATA = get_settings().data_dir  # <checkout>/data, or RLQOPT_DATA_DIR; never site-packages in a wheel
console = Console()

USER, PASSWORD = "matrix", "matrix-secret"
IN_PROCESS = "duckdb in-process"
QUERIES = (1, 5, 9)
POINT_SELECT = "SELECT c_name, c_acctbal FROM customer WHERE c_custkey = {key}"


@dataclass(frozen=True)
class Anchor:
    """A PyPI package that serves DuckDB over the PostgreSQL wire, and how to start it on a file and a port."""

    name: str
    requirements: tuple[str, ...]
    server: Callable[[Path, Path, int], tuple[list[str], dict[str, str]]] | None  # (python, file, port)


def _buenavista(python: Path, database: Path, port: int) -> tuple[list[str], dict[str, str]]:
    env = {"BUENAVISTA_HOST": "127.0.0.1", "BUENAVISTA_PORT": str(port)}
    return [str(python), "-m", "buenavista.examples.duckdb_postgres", str(database)], env


# buenavista 0.5.0 imports pyarrow and dateutil without declaring them, and needs the DuckDB 1.x API.
# riffq publishes no wheel for this platform; its sdist's build fetches git dependencies, so it does not
# install here, and no server runner is written for it until it does.
ANCHORS = (
    Anchor("buenavista", ("buenavista==0.5.0", "duckdb==1.5.6", "pyarrow==26.0.1", "python-dateutil==2.9.0.post0"),
           _buenavista),
    Anchor("riffq", ("riffq==0.1.11",), None),
)  # fmt: skip


@dataclass(frozen=True)
class Install:
    anchor: str
    python: Path | None
    detail: str  # "ok", or why it did not install


def install(anchor: Anchor) -> Install:
    """The anchor's own virtual environment under DATA/anchors/, made once (pip is skipped when it is there)."""
    venv = DATA / "anchors" / anchor.name
    python = venv / "bin" / "python"
    stamp_file = venv / ".installed"
    wanted = "\n".join(anchor.requirements)
    if stamp_file.exists() and stamp_file.read_text() == wanted:
        return Install(anchor.name, python, "ok")
    if not python.exists():
        subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    console.print(f"installing {' '.join(anchor.requirements)} into {venv}")
    run = subprocess.run(
        [str(python), "-m", "pip", "install", "-q", *anchor.requirements], capture_output=True, text=True
    )
    if run.returncode != 0:
        lines = [line.strip() for line in run.stderr.splitlines() if line.strip() and not line.startswith("WARNING:")]
        telling = ("No matching distribution", "failed to resolve", "not found", "error:")
        reason = next((line for key in telling for line in lines if key in line), lines[-1] if lines else "?")
        reason = re.sub(r"\b[\w-]+(\.[\w-]+)*\.(com|org|io|net)\b", "<host>", reason)  # no host names in reports
        return Install(anchor.name, None, f"pip install {anchor.requirements[0]} failed: {reason}")
    stamp_file.write_text(wanted)
    return Install(anchor.name, python, "ok")


# -- servers ----------------------------------------------------------------------------------------------


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextlib.contextmanager
def serving(name: str, database: Path, log: Path, python: Path | None = None) -> Iterator[Target]:
    """`name` (rlqopt or an anchor) serving `database` on a free loopback port until the block ends."""
    port = _free_port()
    env = {**os.environ}
    if name == "rlqopt":
        cmd = [sys.executable, "-m", "rlqopt.server.commands.proxy", "--backend", "duckdb", "--database", str(database)]
        cmd += ["--port", str(port), "--log-level", "WARNING"]
        env["RLQOPT_DUCK_USERS"] = f"{USER}:{PASSWORD}"
    else:
        anchor = next(a for a in ANCHORS if a.name == name)
        assert anchor.server is not None and python is not None
        cmd, extra = anchor.server(python, database, port)
        env.update(extra)
    with log.open("ab") as out:
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, env=env, cwd=REPO)
    try:
        deadline = time.monotonic() + 60
        while True:
            if proc.poll() is not None:
                raise RuntimeError(f"{name} exited ({proc.returncode}) before listening: {log.read_text()[-800:]}")
            with contextlib.suppress(OSError), socket.create_connection(("127.0.0.1", port), timeout=0.5):
                break
            if time.monotonic() > deadline:
                raise RuntimeError(f"{name} did not listen on port {port} within 60 s")
            time.sleep(0.2)
        yield Target(name, "127.0.0.1", port, USER, PASSWORD, "tpch", cpu_probe(proc.pid))
    finally:
        proc.terminate()
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def _v1_copy(source: Path, target: Path) -> None:
    """`source` rewritten in the v1.0.0 storage format, which every DuckDB from 1.0 on reads."""
    target.unlink(missing_ok=True)
    conn = duckdb.connect()
    try:
        conn.execute("ATTACH ? AS src (READ_ONLY)", [str(source)])
        conn.execute("ATTACH ? AS dst (STORAGE_VERSION 'v1.0.0')", [str(target)])
        conn.execute("COPY FROM DATABASE src TO dst")
    finally:
        conn.close()


# -- part 1: the matrix -------------------------------------------------------------------------------------


def matrix(servers: dict[str, Path | None], work: Path) -> list[tuple[str, Cell]]:
    built = work / "matrix-2.duckdb"
    built.unlink(missing_ok=True)
    load_duckdb(built)
    cells: list[tuple[str, Cell]] = []
    for name, python in servers.items():
        database = work / f"matrix-{name}.duckdb"
        _v1_copy(built, database)
        console.print(f"client matrix against {name}")
        with serving(name, database, work / f"{name}.log", python) as target:
            cells += [(name, cell) for cell in run_matrix(target, Workdir(work / name))]
    return cells


# -- part 2: throughput and latency ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Speed:
    round: int
    target: str
    tps: float
    tps_ratio: float  # to the in-process API's in the same round
    q1_ms: float
    q5_ms: float
    q9_ms: float
    q1_ratio: float
    q5_ratio: float
    q9_ratio: float


def _customers(database: Path) -> int:
    conn = duckdb.connect(str(database), read_only=True)
    try:
        found = conn.execute("SELECT max(c_custkey) FROM customer").fetchone()
    finally:
        conn.close()
    assert found is not None
    return int(found[0])


def _in_process_tps(database: Path, clients: int, seconds: float, customers: int) -> float:
    """Point selects from `clients` threads, each on its own cursor of one read-only connection."""
    conn = duckdb.connect(str(database), read_only=True)
    done = [0] * clients
    start = threading.Barrier(clients + 1)
    stop_at = [0.0]

    def work(i: int) -> None:
        cursor = conn.cursor()
        rng = np.random.default_rng(i)
        start.wait()
        while time.perf_counter() < stop_at[0]:
            cursor.execute(POINT_SELECT.format(key="?"), [int(rng.integers(1, customers + 1))]).fetchall()
            done[i] += 1

    threads = [threading.Thread(target=work, args=(i,)) for i in range(clients)]
    for t in threads:
        t.start()
    began = time.perf_counter()
    stop_at[0] = began + seconds
    start.wait()
    for t in threads:
        t.join()
    elapsed = time.perf_counter() - began
    conn.close()
    return sum(done) / elapsed


def _pgbench_tps(target: Target, clients: int, seconds: float, customers: int, work: Path) -> float:
    script = work / "point-select.sql"
    script.write_text(f"\\set key random(1, {customers})\n{POINT_SELECT.format(key=':key')};\n")
    pgbench = sorted(Path("/usr/lib/postgresql").glob("*/bin/pgbench"))[-1:] or [Path(shutil.which("pgbench") or "")]
    env = {**os.environ, "PGPASSWORD": target.password}
    cmd = [str(pgbench[0]), "-n", "-M", "simple", "-f", str(script), "-c", str(clients), "-j", "2"]
    cmd += ["-T", str(int(seconds)), "-h", target.host, "-p", str(target.port), "-U", target.user, target.dbname]
    run = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=seconds + 120)
    found = re.search(r"tps = ([\d.]+)", run.stdout)
    if run.returncode != 0 or found is None:
        console.print(f"[red]pgbench against {target.name} failed:[/red] {run.stderr.strip()[-300:]}")
        return float("nan")
    return float(found.group(1))


def _fetch_all(conn: Any) -> Callable[[str], object]:
    """A DuckDB or a psycopg connection as one function: run a statement and read all of its rows."""
    return lambda sql: conn.execute(sql).fetchall()


def _latencies(run: Callable[[str], object], queries: dict[int, str], repeat: int) -> dict[int, float]:
    out = {}
    for n, sql in queries.items():
        try:
            run(sql)  # warm: the file's pages, and the proxy's plan cache
            times = []
            for _ in range(repeat):
                began = time.perf_counter()
                run(sql)
                times.append((time.perf_counter() - began) * 1000)
            out[n] = statistics.median(times)
        except Exception as exc:
            console.print(f"[red]Q{n} failed:[/red] {str(exc).strip()[:200]}")
            out[n] = float("nan")
    return out


def speed(
    servers: dict[str, Path | None], database: Path, sf: float, clients: int, seconds: float, rounds: int, repeat: int,
    work: Path,
) -> list[Speed]:  # fmt: skip
    queries = {n: validation_queries("duckdb", sf)[n] for n in QUERIES}
    customers = _customers(database)
    targets = [IN_PROCESS, *servers]
    out: list[Speed] = []
    for r in range(rounds):
        order = targets[r % len(targets) :] + targets[: r % len(targets)]
        measured: dict[str, tuple[float, dict[int, float]]] = {}
        for name in order:
            console.print(f"round {r + 1}/{rounds}: {name}")
            if name == IN_PROCESS:
                tps = _in_process_tps(database, clients, seconds, customers)
                local = duckdb.connect(str(database), read_only=True)
                measured[name] = (tps, _latencies(_fetch_all(local), queries, repeat))
                local.close()
                continue
            with serving(name, database, work / f"{name}-speed.log", servers[name]) as target:
                tps = _pgbench_tps(target, clients, seconds, customers, work)
                dsn = f"host={target.host} port={target.port} user={USER} password={PASSWORD} dbname=tpch"
                with psycopg.connect(dsn, autocommit=True) as remote:
                    measured[name] = (tps, _latencies(_fetch_all(remote), queries, repeat))
        base_tps, base_ms = measured[IN_PROCESS]
        for name in targets:
            tps, ms = measured[name]
            out.append(Speed(r, name, tps, tps / base_tps, ms[1], ms[5], ms[9], *(ms[n] / base_ms[n] for n in QUERIES)))
    return out


# -- the report ---------------------------------------------------------------------------------------------


def _median(values: list[float]) -> float:
    good = [v for v in values if v == v]
    return statistics.median(good) if good else float("nan")


def _matrix_table(installs: list[Install], cells: list[tuple[str, Cell]]) -> list[str]:
    names = ["rlqopt", *(i.anchor for i in installs)]
    by = {(server, c.client, c.check): c for server, c in cells}
    lines = ["| client | check | " + " | ".join(names) + " |", "|---|---|" + "---|" * len(names)]
    for client in CLIENTS:
        for check in checks_of(client):
            marks = []
            for name in names:
                cell = by.get((name, client, check))
                marks.append("–" if cell is None else "works" if cell.ok else "**fails**")
            lines.append(f"| {client} | {check} | " + " | ".join(marks) + " |")
    return lines


def write_report(
    installs: list[Install], cells: list[tuple[str, Cell]], speeds: list[Speed], args: argparse.Namespace
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    RESULTS.mkdir(parents=True, exist_ok=True)
    with (RESULTS / "duckdb-backend.csv").open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["server", "client", "check", "works", "detail"])
        for server, cell in cells:
            writer.writerow([server, cell.client, cell.check, cell.ok, cell.detail])
    if speeds:
        with (RESULTS / "duckdb-backend-speed.csv").open("w", newline="") as fh:
            speed_writer = csv.DictWriter(fh, fieldnames=list(asdict(speeds[0])))
            speed_writer.writeheader()
            speed_writer.writerows(asdict(s) for s in speeds)

    names = ["rlqopt", *(i.anchor for i in installs)]
    totals = {n: (sum(c.ok for s, c in cells if s == n), sum(1 for s, _ in cells if s == n)) for n in names}
    targets = list(dict.fromkeys(s.target for s in speeds))
    summary = {
        t: {
            k: _median([getattr(s, k) for s in speeds if s.target == t])
            for k in ("tps", "tps_ratio", "q1_ms", "q5_ms", "q9_ms", "q1_ratio", "q5_ratio", "q9_ratio")
        }
        for t in targets
    }
    lines = [
        "# The embedded DuckDB backend against buenavista and riffq",
        "",
        f"_{stamp()}; generated by `python -m rlqopt.bench.duckdb_backend --sf {args.sf:g} --clients {args.clients} "
        f"--seconds {args.seconds:g} --rounds {args.rounds} --repeat {args.repeat}`._",
        "",
        "## Anchors",
        "",
        "| anchor | installed |",
        "|---|---|",
        *(f"| {i.anchor} | {i.detail} |" for i in installs),
        "",
        "## The client matrix",
        "",
        "The cells of `tests/test_clients.py` (`bench/client_matrix.py`), each server on a fresh copy of the",
        "matrix's TPC-H-like file; `–`: not run (the server did not install). Why each cell failed is in",
        "`duckdb-backend.csv`.",
        "",
        "| server | cells that work |",
        "|---|---|",
        *(f"| {n} | {ok} of {total} |" if total else f"| {n} | not run |" for n, (ok, total) in totals.items()),
        "",
        *_matrix_table(installs, cells),
        "",
        f"## Throughput and latency, TPC-H sf {args.sf:g}",
        "",
        f"SELECT-only throughput: {args.clients} clients of random `customer` point selects for {args.seconds:g} s",
        "(pgbench `-M simple` against a server; Python threads on cursors of one connection in process).",
        f"Q1, Q5, Q9: median of {args.repeat} runs after a warm-up, validation parameters. Medians over",
        f"{args.rounds} interleaved rounds; each ratio is to the in-process API in the same round (throughput:",
        "higher is better; latency: lower is better).",
        "",
        "| target | TPS | TPS ratio | Q1 ms | Q5 ms | Q9 ms | Q1 ratio | Q5 ratio | Q9 ratio |",
        "|---|---|---|---|---|---|---|---|---|",
        *(
            f"| {t} | {v['tps']:.0f} | {v['tps_ratio']:.2f} | {v['q1_ms']:.0f} | {v['q5_ms']:.0f} | "
            f"{v['q9_ms']:.0f} | {v['q1_ratio']:.2f} | {v['q5_ratio']:.2f} | {v['q9_ratio']:.2f} |"
            for t, v in summary.items()
        ),
        "",
    ]
    (RESULTS / "duckdb-backend.md").write_text("\n".join(lines))

    if not speeds:
        lines[-3:] = ["Not run (`--skip-speed`).", ""]
        (RESULTS / "duckdb-backend.md").write_text("\n".join(lines))
    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 4))
    shown = [t for t in targets if t != IN_PROCESS]
    left.bar(shown, [summary[t]["tps_ratio"] for t in shown], color="tab:blue")
    left.axhline(1.0, color="grey", lw=0.8)
    left.set_title(f"point-select throughput / in-process ({args.clients} clients)")
    width = 0.8 / max(1, len(shown))
    for i, t in enumerate(shown):
        xs = [q + i * width for q in range(len(QUERIES))]
        right.bar(xs, [summary[t][f"q{n}_ratio"] for n in QUERIES], width, label=t)
    right.set_xticks([q + width * (len(shown) - 1) / 2 for q in range(len(QUERIES))], [f"Q{n}" for n in QUERIES])
    right.axhline(1.0, color="grey", lw=0.8)
    right.set_title(f"TPC-H sf {args.sf:g} latency / in-process (lower is better)")
    if shown:
        right.legend()
    save_figure(fig, RESULTS / "duckdb-backend.png")

    table = Table(title="client matrix")
    table.add_column("server")
    table.add_column("cells that work")
    for n, (ok, total) in totals.items():
        table.add_row(n, f"{ok}/{total}" if total else "not run")
    console.print(table)
    console.print("\n".join(lines[-len(summary) - 2 :]))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sf", type=float, default=1.0, help="TPC-H scale factor for part 2")
    parser.add_argument("--clients", type=int, default=8, help="concurrent clients for throughput")
    parser.add_argument("--seconds", type=float, default=10.0, help="seconds of each throughput run")
    parser.add_argument("--rounds", type=int, default=3, help="interleaved rounds of part 2")
    parser.add_argument("--repeat", type=int, default=3, help="timed runs of each query per round")
    parser.add_argument("--skip-speed", action="store_true", help="only the client matrix")
    args = parser.parse_args()

    work = DATA / "duckdb-backend"
    work.mkdir(parents=True, exist_ok=True)
    installs = [install(a) for a in ANCHORS]
    servers: dict[str, Path | None] = {"rlqopt": None}
    servers.update({i.anchor: i.python for i, a in zip(installs, ANCHORS, strict=True) if i.python and a.server})
    cells = matrix(servers, work)
    speeds: list[Speed] = []
    if not args.skip_speed:
        source = DATA / f"tpch-sf{args.sf:g}.duckdb"
        if not source.exists():
            subprocess.run(
                [sys.executable, "-m", "rlqopt.server.cli", "workload", "tpch-data", "--sf", f"{args.sf:g}",
                 "--engine", "duckdb", "--database", str(source)],
                check=True, cwd=REPO, env={**os.environ, "RLQOPT_STATEMENT_TIMEOUT_S": "7200"},  # sf 1 on 2 cores
            )  # fmt: skip
        database = work / f"tpch-sf{args.sf:g}-v1.duckdb"
        if not database.exists():
            _v1_copy(source, database)
        speeds = speed(servers, database, args.sf, args.clients, args.seconds, args.rounds, args.repeat, work)
    write_report(installs, cells, speeds, args)


if __name__ == "__main__":
    main()
