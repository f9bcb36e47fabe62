"""What the proxy costs: pgbench -S throughput through rlqopt, directly, and through PgBouncer; JOB latency added.

Part 1 runs ``pgbench -S`` (select-only, simple protocol) with the same clients and duration
five ways, interleaved in rounds so that load from elsewhere on a shared machine hits all
alike: straight at PostgreSQL; through ``rlqopt proxy`` with interception on (a separate
process, as deployed), once as shipped (quiet sessions relayed by the C thread,
`server/proxy/_relay.c`) and once with ``--no-c-relay`` (every byte through the Python
relay); through PgBouncer in session mode (started here on loopback, installed with
apt-get when missing); and through a bare uvloop relay (`bench.relay_floor`: a one-line
Python callback per chunk, nothing inspected), the floor of any relay written on the event
loop. Each is reported as a ratio of its TPS to direct TPS measured in the same run.

Part 2 runs every JOB query (on the synthetic IMDB the workloads package builds) directly
and through the proxy, which rewrites it. The proxy's first run of a text includes
planning; later runs hit its rewrite cache. Added latency is proxy minus direct wall
time per query, reported separately from the planning time the proxy logged, and the
query's own plan change is part of it (that is what a client would see).

    .venv/bin/python -m rlqopt.bench.proxy          # 10 x 3 s of pgbench per target, all JOB queries
    .venv/bin/python -m rlqopt.bench.proxy --seconds 3 --rounds 1 --job-limit 10   # a quick look

Writes docs/results/proxy.md, proxy_tps.csv, proxy_job.csv and proxy.png.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import math
import os
import re
import shutil
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass
from pathlib import Path

import psycopg
from psycopg.conninfo import conninfo_to_dict, make_conninfo
from rich.console import Console
from rich.progress import Progress, track
from rich.table import Table

from rlqopt.bench.results import RESULTS, save_figure, stamp
from rlqopt.connectors import Settings
from rlqopt.connectors.pg_databases import ensure_database
from rlqopt.optimizer.templates import template_id

PG_BIN = Path("/usr/lib/postgresql/15/bin")
BARE = "bare relay"  # bench.relay_floor's target name
PYTHON_RELAY = "rlqopt, Python relay"  # rlqopt proxy --no-c-relay
console = Console()


@dataclass(frozen=True)
class TpsRun:
    target: str
    clients: int
    seconds: int
    tps: float
    latency_ms: float
    transactions: int
    failed: int
    ratio_to_direct: float
    proxy_cpu_us_per_txn: float  # the proxy process's own CPU time per transaction (NaN for direct)
    proxy_user_us_per_txn: float  # ... of it in user space (the proxy's own code, its interpreter, its event loop)
    proxy_sys_us_per_txn: float  # ... of it in the kernel (socket reads and writes, wake-ups)


@dataclass(frozen=True)
class JobRun:
    query: str
    direct_ms: float
    proxy_first_ms: float
    proxy_cached_ms: float
    planning_ms: float
    added_first_ms: float
    added_cached_ms: float
    rewritten: bool


# -- processes -------------------------------------------------------------------


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _wait_port(port: int, proc: subprocess.Popen[bytes], what: str, timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise SystemExit(f"{what} exited with code {proc.returncode} before listening on port {port}")
        with contextlib.suppress(OSError), socket.create_connection(("127.0.0.1", port), timeout=0.5):
            return
        time.sleep(0.1)
    raise SystemExit(f"{what} did not listen on port {port} within {timeout_s:g}s")


@contextlib.contextmanager
def _process(cmd: list[str], port: int, what: str, log: Path, **kw: object) -> Iterator[subprocess.Popen[bytes]]:
    with log.open("wb") as out:
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, **kw)  # type: ignore[call-overload]
        try:
            _wait_port(port, proc, what)
            yield proc
        finally:
            proc.terminate()
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def _pgbouncer_binary() -> str:
    found = shutil.which("pgbouncer") or ("/usr/sbin/pgbouncer" if Path("/usr/sbin/pgbouncer").exists() else None)
    if found:
        return found
    if os.geteuid() == 0 and shutil.which("apt-get"):
        console.print("pgbouncer is missing: installing the Debian package with apt-get")
        subprocess.run(["apt-get", "update", "-q"], check=False, capture_output=True)
        subprocess.run(["apt-get", "install", "-y", "-q", "pgbouncer"], check=True, capture_output=True)
        return shutil.which("pgbouncer") or "/usr/sbin/pgbouncer"
    raise SystemExit("pgbouncer is not installed: run `sudo apt-get install -y pgbouncer` and start this again")


@contextlib.contextmanager
def _pgbouncer(dsn: str, workdir: Path) -> Iterator[tuple[int, int]]:
    """PgBouncer in session mode on loopback, trusting the local user as PostgreSQL does here."""
    info = conninfo_to_dict(dsn)
    port = _free_port()
    workdir.chmod(0o777)  # pgbouncer refuses to run as root, so it may run as postgres and write here
    (workdir / "users.txt").write_text(f'"{info["user"]}" ""\n')
    ini = workdir / "pgbouncer.ini"
    ini.write_text(
        "[databases]\n"
        f"* = host={info.get('host', '127.0.0.1')} port={info.get('port', 5432)}\n"
        "[pgbouncer]\n"
        f"listen_addr = 127.0.0.1\nlisten_port = {port}\nunix_socket_dir =\n"
        f"auth_type = trust\nauth_file = {workdir / 'users.txt'}\npool_mode = session\n"
        "max_client_conn = 200\ndefault_pool_size = 50\n"
        f"logfile = {workdir / 'pgbouncer.log'}\npidfile = {workdir / 'pgbouncer.pid'}\n"
    )
    for path in workdir.iterdir():
        path.chmod(0o666)
    cmd = [_pgbouncer_binary(), str(ini)]
    if os.geteuid() == 0:
        cmd[1:1] = ["-u", "postgres"]
    with _process(cmd, port, "pgbouncer", workdir / "pgbouncer.out") as proc:
        yield port, proc.pid


@contextlib.contextmanager
def _rlqopt(dsn: str, log: Path, *, c_relay: bool = True, guard: bool = True) -> Iterator[tuple[int, int]]:
    port = _free_port()
    cmd = [sys.executable, "-m", "rlqopt.server.commands.proxy", "--port", str(port), "--dsn", dsn, "--log-level",
           "INFO"]
    cmd.append("--c-relay" if c_relay else "--no-c-relay")
    cmd.append("--guard" if guard else "--no-guard")
    with _process(cmd, port, "rlqopt proxy", log, cwd=Path(__file__).resolve().parent.parent) as proc:
        yield port, proc.pid


@contextlib.contextmanager
def _bare_relay(dsn: str, log: Path) -> Iterator[tuple[int, int]]:
    info = conninfo_to_dict(dsn)
    port = _free_port()
    upstream = [str(info.get("host") or "127.0.0.1"), str(info.get("port") or 5432)]
    cmd = [sys.executable, "-m", "rlqopt.bench.relay_floor", str(port), *upstream]
    with _process(cmd, port, "bare uvloop relay", log, cwd=Path(__file__).resolve().parent.parent) as proc:
        yield port, proc.pid


# -- part 1: pgbench --------------------------------------------------------------


def _pgbench(dsn: str, port: int, args: list[str]) -> str:
    info = conninfo_to_dict(dsn)
    cmd = [str(PG_BIN / "pgbench"), "-h", "127.0.0.1", "-p", str(port), "-U", str(info["user"]), *args]
    run = subprocess.run([*cmd, str(info["dbname"])], capture_output=True, text=True)
    if run.returncode != 0:
        raise SystemExit(f"pgbench failed on port {port}: {run.stderr.strip()}")
    return run.stdout


def _number(pattern: str, text: str) -> float:
    found = re.search(pattern, text)
    if found is None:
        raise SystemExit(f"pgbench output lacks {pattern!r}:\n{text}")
    return float(found.group(1))


def _cpu_s(pid: int | None) -> tuple[float, float]:
    """(user, system) CPU seconds a process has used so far (from /proc; zeros for no process)."""
    if pid is None:
        return 0.0, 0.0
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    tick = os.sysconf("SC_CLK_TCK")
    return int(fields[11]) / tick, int(fields[12]) / tick


def _event_loop(log: Path) -> str:
    """Which event loop the rlqopt proxy says it runs on (its start-up log line)."""
    found = re.search(r"(\w+) event loop\)", log.read_text(errors="replace"))
    return found.group(1) if found else "unknown"


def _tps_run(target: str, dsn: str, port: int, pid: int | None, clients: int, threads: int, seconds: int) -> TpsRun:
    user0, sys0 = _cpu_s(pid)
    out = _pgbench(dsn, port, ["-S", "-n", "-c", str(clients), "-j", str(threads), "-T", str(seconds)])
    user1, sys1 = _cpu_s(pid)
    transactions = int(_number(r"number of transactions actually processed: (\d+)", out))

    def per_txn(cpu_s: float) -> float:
        return cpu_s * 1e6 / transactions if pid is not None and transactions else float("nan")

    return TpsRun(
        target,
        clients,
        seconds,
        _number(r"tps = ([\d.]+)", out),
        _number(r"latency average = ([\d.]+) ms", out),
        transactions,
        int(_number(r"number of failed transactions: (\d+)", out)),
        0.0,
        per_txn(user1 - user0 + sys1 - sys0),
        per_txn(user1 - user0),
        per_txn(sys1 - sys0),
    )


def run_tps(
    server_dsn: str, *, clients: int, threads: int, seconds: int, rounds: int, scale: int, workdir: Path
) -> tuple[list[TpsRun], list[TpsRun], str]:
    """Each target gets `rounds` runs of `seconds`, interleaved, so load from elsewhere hits all of them alike."""
    dsn = ensure_database(server_dsn, "rlqopt_bench_pgbench")
    info = conninfo_to_dict(dsn)
    direct_port = int(str(info.get("port") or 5432))
    console.print(f"pgbench -i -s {scale} on {info['dbname']}")
    _pgbench(dsn, direct_port, ["-i", "-q", "-s", str(scale)])
    with psycopg.connect(dsn, autocommit=True) as conn:
        conn.execute("CHECKPOINT")  # write out the load now rather than during a measured run
    runs: list[TpsRun] = []
    by_round: list[TpsRun] = []
    with (
        _rlqopt(dsn, workdir / "rlqopt-pgbench.log") as rl,
        _rlqopt(dsn, workdir / "rlqopt-python-pgbench.log", c_relay=False) as rp,
        _pgbouncer(dsn, workdir) as pb,
        _bare_relay(dsn, workdir / "bare-relay.log") as br,
    ):
        targets: list[tuple[str, int, int | None]] = [
            ("direct", direct_port, None),
            ("rlqopt", *rl),
            (PYTHON_RELAY, *rp),
            ("pgbouncer", *pb),
            (BARE, *br),
        ]
        for target, port, pid in targets:  # warm-up, not recorded: caches, the proxies' first connections
            _tps_run(target, dsn, port, pid, clients, threads, 1)
        # Each round runs the targets in a rotated order, so no target always follows the same one.
        n = len(targets)
        schedule = [targets[k % n :] + targets[: k % n] for k in range(rounds)]
        with Progress(console=console) as progress:
            task = progress.add_task(
                f"pgbench -S, {clients} clients, {rounds} x {seconds}s per target", total=n * rounds
            )
            for order in schedule:
                done = {t: _tps_run(t, dsn, port, pid, clients, threads, seconds) for t, port, pid in order}
                progress.advance(task, n)
                runs += done.values()
                by_round += [
                    TpsRun(**{**asdict(r), "ratio_to_direct": r.tps / done["direct"].tps}) for r in done.values()
                ]
    merged = []
    for target, _, _ in targets:
        mine = [r for r in runs if r.target == target]
        total = sum(r.transactions for r in mine)

        def weighted(field: str, mine: list[TpsRun] = mine, total: int = total) -> float:
            return sum(getattr(r, field) * r.transactions for r in mine) / total

        merged.append(
            TpsRun(
                target,
                clients,
                seconds * rounds,
                total / (seconds * rounds),
                statistics.fmean(r.latency_ms for r in mine),
                total,
                sum(r.failed for r in mine),
                0.0,
                weighted("proxy_cpu_us_per_txn"),
                weighted("proxy_user_us_per_txn"),
                weighted("proxy_sys_us_per_txn"),
            )
        )
    direct = merged[0].tps
    loop = _event_loop(workdir / "rlqopt-pgbench.log")
    return [TpsRun(**{**asdict(r), "ratio_to_direct": r.tps / direct}) for r in merged], by_round, loop


# -- part 2: JOB latency ----------------------------------------------------------


def _timed(conn: psycopg.Connection[tuple[object, ...]], text: str) -> tuple[float, list[tuple[object, ...]]]:
    start = time.perf_counter()
    rows = conn.execute(text.encode()).fetchall()
    return (time.perf_counter() - start) * 1000, rows


_REWRITE_LINE = re.compile(r"rewrite original=(\w+) rewritten=\w+ planning_ms=([\d.]+) cached=False")


def run_job(job_dsn: str, queries: dict[str, str], workdir: Path, repeats: int) -> list[JobRun]:
    """A query's first run through the proxy plans it, so it happens once; direct and cached runs alternate
    `repeats` times and their medians are kept, so one noisy run on a shared machine does not make a figure."""
    log = workdir / "rlqopt-job.log"
    info = conninfo_to_dict(job_dsn)
    results: list[tuple[str, float, float, float]] = []
    # Unguarded: the guard would run each template natively first and plan it in the background, so the first run
    # would not include planning and the cached runs would not be the rewrite this part times.
    with _rlqopt(job_dsn, log, guard=False) as (port, _pid):
        via = make_conninfo(**{**info, "host": "127.0.0.1", "port": port})  # type: ignore[arg-type]
        with psycopg.connect(job_dsn, autocommit=True) as direct, psycopg.connect(via, autocommit=True) as proxied:
            for name, text in track(list(queries.items()), description="JOB direct vs proxy", console=console):
                _, expected = _timed(direct, text)  # warm the buffer cache so both sides read the same pages
                first_ms, got = _timed(proxied, text)
                direct_runs: list[float] = []
                cached_runs: list[float] = []
                for _ in range(repeats):
                    direct_ms, _ = _timed(direct, text)
                    cached_ms, again = _timed(proxied, text)
                    direct_runs.append(direct_ms)
                    cached_runs.append(cached_ms)
                    if got != again:
                        raise SystemExit(f"JOB {name}: the proxy's cached rewrite returned a different result")
                if sorted(map(repr, got)) != sorted(map(repr, expected)):
                    raise SystemExit(f"JOB {name}: the proxy returned a different result")
                results.append((name, statistics.median(direct_runs), first_ms, statistics.median(cached_runs)))
        time.sleep(0.5)  # let the proxy flush its log
    planning = {m.group(1): float(m.group(2)) for m in _REWRITE_LINE.finditer(log.read_text())}
    runs = []
    for name, direct_ms, first_ms, cached_ms in results:
        fp = template_id(queries[name])
        runs.append(
            JobRun(
                name,
                direct_ms,
                first_ms,
                cached_ms,
                planning.get(fp, 0.0),
                first_ms - direct_ms,
                cached_ms - direct_ms,
                fp in planning,
            )
        )
    return runs


def _job_database(server_dsn: str, sf: float, workdir: Path) -> tuple[str, dict[str, str]]:
    """The synthetic IMDB at `sf` in its own PostgreSQL database (rebuilt each run) and the 113 JOB texts."""
    from rlqopt.connectors.postgres import PostgresConnector
    from rlqopt.workloads.imdb import synth
    from rlqopt.workloads.job import load_queries

    with psycopg.connect(server_dsn, autocommit=True) as admin:
        admin.execute("DROP DATABASE IF EXISTS rlqopt_bench_imdb WITH (FORCE)")
    dsn = ensure_database(server_dsn, "rlqopt_bench_imdb")
    console.print(f"synthetic IMDB sf={sf} into rlqopt_bench_imdb")
    files = synth.generate_files(sf, 0, workdir / "imdb", show_progress=True)
    target = PostgresConnector(dsn)
    try:
        synth.load_imdb_synth(target, files, show_progress=True)
    finally:
        target.close()
    return dsn, load_queries(dialect="postgres")


# -- report -------------------------------------------------------------------------


def _pct(values: list[float], q: float) -> float:
    ordered = sorted(values)
    if not ordered:
        return float("nan")
    return ordered[min(len(ordered) - 1, round(q * (len(ordered) - 1)))]


def _us(value: float) -> str:
    return "-" if math.isnan(value) else f"{value:.1f}"


def _cpu_verdict(rl: TpsRun, pb: TpsRun) -> str:
    """The CPU comparison in words, with where the difference lies (user or kernel time), from the measured split."""
    user_gap, sys_gap = (
        rl.proxy_user_us_per_txn - pb.proxy_user_us_per_txn,
        rl.proxy_sys_us_per_txn - pb.proxy_sys_us_per_txn,
    )
    return (
        f"CPU per transaction: rlqopt {rl.proxy_cpu_us_per_txn:.1f} µs ({rl.proxy_user_us_per_txn:.1f} user + "
        f"{rl.proxy_sys_us_per_txn:.1f} system), PgBouncer {pb.proxy_cpu_us_per_txn:.1f} µs "
        f"({pb.proxy_user_us_per_txn:.1f} + {pb.proxy_sys_us_per_txn:.1f}): "
        f"{rl.proxy_cpu_us_per_txn / pb.proxy_cpu_us_per_txn:.2f}x PgBouncer's ({user_gap:+.1f} µs user, "
        f"{sys_gap:+.1f} µs system). pgbench's sessions never need Python after start-up, so rlqopt relays them "
        "on its C thread (one epoll loop over every quiet session, as PgBouncer's libevent loop is): the same "
        "system calls per transaction, and a lexical check and a header walk per message in C."
    )


def _floor_note(py: TpsRun, pb: TpsRun, bare: TpsRun, loop: str) -> str:
    """Why the relay is in C: what the Python relay and the bare event-loop relay cost, from the measured figures."""
    return (
        f"With the C relay off (`--no-c-relay`, every byte through Python on the {loop} event loop) rlqopt spent "
        f"{py.proxy_cpu_us_per_txn:.1f} µs per transaction ({py.proxy_user_us_per_txn:.1f} user) at a ratio of "
        f"{py.ratio_to_direct:.2f}. The bare relay (`bench/relay_floor.py`: uvloop, a one-line Python callback per "
        f"chunk, nothing framed or inspected; not a proxy, only the reference) spent "
        f"{bare.proxy_cpu_us_per_txn:.1f} µs ({bare.proxy_user_us_per_txn:.1f} user) at {bare.ratio_to_direct:.2f}: "
        f"that much any relay on this event loop and interpreter pays before doing any work, "
        f"{bare.proxy_user_us_per_txn - pb.proxy_user_us_per_txn:+.1f} µs of user time above PgBouncer's, which is "
        "why the data plane for sessions that need no editing is compiled code."
    )


def _paired(rounds: list[TpsRun], a: str, b: str) -> list[float]:
    """Per round, target a's TPS over target b's, sorted: rounds are consecutive groups of one run per target."""
    tps_a = [r.tps for r in rounds if r.target == a]
    tps_b = [r.tps for r in rounds if r.target == b]
    return sorted(x / y for x, y in zip(tps_a, tps_b, strict=True))


def _write(
    tps: list[TpsRun],
    tps_rounds: list[TpsRun],
    job: list[JobRun],
    out: Path,
    command: str,
    load: float,
    loop: str,
    job_repeats: int,
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    with (out / "proxy_tps.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(asdict(tps[0])))
        writer.writeheader()
        writer.writerows(asdict(r) for r in tps)
    with (out / "proxy_tps_rounds.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(asdict(tps_rounds[0])))
        writer.writeheader()
        writer.writerows(asdict(r) for r in tps_rounds)
    if job:
        with (out / "proxy_job.csv").open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(asdict(job[0])))
            writer.writeheader()
            writer.writerows(asdict(r) for r in job)

    fig, axes = plt.subplots(1, 2 if job else 1, figsize=(12 if job else 6.5, 4.5), squeeze=False)
    ax = axes[0][0]
    ax.bar([r.target for r in tps], [r.ratio_to_direct for r in tps], color=["#888", "#2a7", "#9d9", "#37c", "#bbb"])
    for i, r in enumerate(tps):
        ax.text(i, r.ratio_to_direct, f"{r.ratio_to_direct:.2f}\n{r.tps:,.0f} tps", ha="center", va="bottom")
    ax.tick_params(axis="x", labelrotation=20)
    ax.set_ylabel("TPS / direct TPS")
    ax.set_ylim(0, 1.25)
    ax.set_title(f"pgbench -S, {tps[0].clients} clients, {tps[0].seconds}s per target")
    if job:
        ax = axes[0][1]
        rewritten = [r for r in job if r.rewritten]
        ax.boxplot(
            [[r.planning_ms for r in rewritten], [r.added_first_ms for r in job], [r.added_cached_ms for r in job]],
            tick_labels=["planning", "added (1st run)", "added (cached)"],
        )
        ax.axhline(0, color="#999", lw=0.8)
        ax.set_yscale("symlog", linthresh=10)  # a few slow rewrites would flatten the rest on a linear axis
        ax.set_ylabel("ms (linear to 10, logarithmic beyond)")
        ax.set_title(f"JOB through the proxy ({len(job)} queries)")
    save_figure(fig, out / "proxy.png")

    lines = [
        "# Proxy overhead",
        "",
        f"Measured: {stamp()}.",
        "",
        f"Produced by `{command}` on {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, "
        f"{os.cpu_count()} cores shared by the clients, the proxies and PostgreSQL (and, on the development "
        f"machine, other work: the 1-minute load average was {load:.1f} when the run started, so single runs "
        "vary; the per-round ratios are in `proxy_tps_rounds.csv`).",
        "",
        "## pgbench -S throughput",
        "",
        "| target | TPS | ratio to direct | avg latency (ms) | transactions | failed "
        "| proxy CPU per txn (µs) | of it user (µs) | of it system (µs) |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    lines += [
        f"| {r.target} | {r.tps:,.0f} | {r.ratio_to_direct:.2f} | {r.latency_ms:.3f} | {r.transactions} | {r.failed} "
        f"| {_us(r.proxy_cpu_us_per_txn)} | {_us(r.proxy_user_us_per_txn)} | {_us(r.proxy_sys_us_per_txn)} |"
        for r in tps
    ]
    spread = {
        t: sorted(r.ratio_to_direct for r in tps_rounds if r.target == t)
        for t in ("rlqopt", PYTHON_RELAY, "pgbouncer", BARE)
    }
    lines += [
        "",
        "Ratio per round (each run over its own round's direct run): "
        + "; ".join(f"{t} {', '.join(f'{v:.2f}' for v in vals)}" for t, vals in spread.items())
        + ".",
    ]
    by = {r.target: r for r in tps}
    verdict = "meets" if by["rlqopt"].ratio_to_direct >= by["pgbouncer"].ratio_to_direct else "falls short of"
    medians = {t: statistics.median(vals) for t, vals in spread.items()}
    paired = _paired(tps_rounds, "rlqopt", "pgbouncer")
    lines += [
        "",
        f"rlqopt (interception on) {verdict} the target of at least PgBouncer's ratio over the whole run "
        f"({by['rlqopt'].ratio_to_direct:.3f} vs {by['pgbouncer'].ratio_to_direct:.3f}; median of the rounds "
        f"{medians['rlqopt']:.3f} vs {medians['pgbouncer']:.3f}). Paired by round (both ran within the same "
        f"round), rlqopt's TPS over PgBouncer's has median {statistics.median(paired):.3f} "
        f"(range {paired[0]:.2f}-{paired[-1]:.2f}; above 1 in {sum(p > 1 for p in paired)} of {len(paired)} rounds). "
        "pgbench's point queries have one relation, so the proxy's pre-filter passes them through "
        "without calling the optimizer; what is measured is the relay itself. On a machine shared with other "
        "work the TPS ratios move a lot from round to round; the CPU each proxy process spends per transaction "
        "(its user + system time from /proc over the transactions it relayed) is the steadier comparison.",
        "",
        _cpu_verdict(by["rlqopt"], by["pgbouncer"]),
        "",
        _floor_note(by[PYTHON_RELAY], by["pgbouncer"], by[BARE], loop),
        "",
    ]
    if job:
        rewritten = [r for r in job if r.rewritten]
        lines += [
            "## JOB latency added by interception",
            "",
            f"{len(job)} queries, {len(rewritten)} rewritten. Added = proxy wall time minus direct wall time "
            "for the same text (it includes the effect of the forced join order on execution; the proxy runs "
            "unguarded, so every rewrite is served). Direct and cached "
            f"runs: medians of {job_repeats} interleaved runs per query; the first run happens once (it plans).",
            "",
            "| measure | p50 (ms) | p95 (ms) |",
            "|---|---:|---:|",
            f"| planning (proxy log) | {_pct([r.planning_ms for r in rewritten], 0.5):.2f} "
            f"| {_pct([r.planning_ms for r in rewritten], 0.95):.2f} |",
            f"| added, first run (planning + relay + plan change) | {_pct([r.added_first_ms for r in job], 0.5):.2f} "
            f"| {_pct([r.added_first_ms for r in job], 0.95):.2f} |",
            f"| added, cached rewrite (relay + plan change) | {_pct([r.added_cached_ms for r in job], 0.5):.2f} "
            f"| {_pct([r.added_cached_ms for r in job], 0.95):.2f} |",
            f"| direct execution | {_pct([r.direct_ms for r in job], 0.5):.2f} "
            f"| {_pct([r.direct_ms for r in job], 0.95):.2f} |",
            "",
        ]
    else:
        lines += ["## JOB latency", "", "Not measured in this run (--skip-job).", ""]
    lines += ["![proxy](proxy.png)", "", "Raw numbers: `proxy_tps.csv`" + (", `proxy_job.csv`." if job else "."), ""]
    (out / "proxy.md").write_text("\n".join(lines))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--dsn", default=None, help="maintenance DSN of the PostgreSQL server (RLQOPT_PG_DSN)")
    parser.add_argument("--seconds", type=int, default=3, help="length of one pgbench run")
    parser.add_argument("--rounds", type=int, default=10, help="interleaved runs per target (30 s in all by default)")
    parser.add_argument("--clients", type=int, default=8)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--scale", type=int, default=10, help="pgbench -i scale factor")
    parser.add_argument("--job-limit", type=int, default=0, help="run only the first N JOB queries (0: all)")
    parser.add_argument("--job-repeats", type=int, default=3, help="direct and cached runs per query (medians kept)")
    parser.add_argument("--imdb-sf", type=float, default=0.01, help="scale of the synthetic IMDB for the JOB part")
    parser.add_argument("--skip-job", action="store_true")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    server_dsn = args.dsn or Settings().pg_dsn
    command = "python -m rlqopt.bench.proxy" + ("" if argv is None else " " + " ".join(argv))
    if argv is None and len(sys.argv) > 1:
        command += " " + " ".join(sys.argv[1:])
    with tempfile.TemporaryDirectory(prefix="rlqopt-bench-proxy-") as tmp:
        workdir = Path(tmp)
        load_before = os.getloadavg()[0]
        tps, tps_rounds, loop = run_tps(
            server_dsn,
            clients=args.clients,
            threads=args.threads,
            seconds=args.seconds,
            rounds=args.rounds,
            scale=args.scale,
            workdir=workdir,
        )
        job: list[JobRun] = []
        if not args.skip_job:
            dsn, queries = _job_database(server_dsn, args.imdb_sf, workdir)
            if args.job_limit:
                queries = dict(list(queries.items())[: args.job_limit])
            job = run_job(dsn, queries, workdir, args.job_repeats)
    table = Table("target", "TPS", "ratio", "latency ms", "failed", "proxy CPU µs/txn", "user", "system")
    for r in tps:
        table.add_row(
            r.target,
            f"{r.tps:,.0f}",
            f"{r.ratio_to_direct:.2f}",
            f"{r.latency_ms:.3f}",
            str(r.failed),
            _us(r.proxy_cpu_us_per_txn),
            _us(r.proxy_user_us_per_txn),
            _us(r.proxy_sys_us_per_txn),
        )
    console.print(table)
    if job:
        jt = Table("JOB measure", "p50 ms", "p95 ms")
        for label, values in (
            ("planning", [r.planning_ms for r in job if r.rewritten]),
            ("added (first)", [r.added_first_ms for r in job]),
            ("added (cached)", [r.added_cached_ms for r in job]),
        ):
            jt.add_row(label, f"{_pct(values, 0.5):.2f}", f"{_pct(values, 0.95):.2f}")
        console.print(jt)
        console.print(f"median direct JOB time {statistics.median(r.direct_ms for r in job):.1f} ms")
    _write(tps, tps_rounds, job, args.out, command, load_before, loop, args.job_repeats)
    console.print(f"wrote {args.out / 'proxy.md'}")


if __name__ == "__main__":
    main()
