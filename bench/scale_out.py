"""Scale-out on Ray: parallel search and training-round speed-ups, Ray's own costs, and larger-than-memory cleaning.

Writes docs/results/scale-out.md + .csv + .png. Serial and parallel runs alternate in one process (serial,
parallel, serial, ...) so both see the same machine load; Ray is started once, before any timing, and its
start is reported on its own.

* (a) search: `cleaning.search` against `search_parallel` with 2 workers on a generated FD table
  (`cleaning.synthetic`, default 1M rows), on Ray to the end ("parallel") and as a job runs it, in-process
  once its probe finds the blocks' searches too small a share ("adaptive"); the programs must be equal.
  Serial runs report the share and the speed-up ceiling it gives 2 workers.
* (b) training round: `measure_arms` on one PostgreSQL database against the same round over 2 replica
  databases (one Ray actor each) holding the same tables; the same arms must run.
* (c) Ray's costs: start-up, a no-op task's round trip (one at a time) and its cost in a batch of 1000,
  and a tiny search job (below the threshold) with and without Ray.
* (d) out of core: a lineitem-like table generated inside PostgreSQL and DuckDB (default 10M rows) with
  injected FD errors, cleaned by `cleaning.out_of_core` in a child process whose peak RSS is read from
  the kernel; and the same program check against the in-memory search on a 1M-row table.

    .venv/bin/python -m rlqopt.bench.scale_out [--part a b c d] [--reps 3] [--rows 1000000] [--large-rows 10000000]
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import resource
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from contextlib import ExitStack
from functools import partial
from typing import Any

import matplotlib
import pandas as pd
from psycopg.conninfo import make_conninfo

from rlqopt.bench.results import RESULTS, save_figure, stamp
from rlqopt.cleaning import Program, parse_spec, search
from rlqopt.cleaning.out_of_core import clean_large_table
from rlqopt.cleaning.parallel_search import search_parallel
from rlqopt.cleaning.synthetic import dirty_table
from rlqopt.connectors import Connector
from rlqopt.connectors.duckdb import DuckDBConnector
from rlqopt.connectors.pg_databases import scratch_database
from rlqopt.connectors.postgres import PostgresConnector
from rlqopt.connectors.settings import get_settings

matplotlib.use("Agg")
import matplotlib.pyplot as plt

Row = dict[str, Any]


def _timed(fn: Callable[[], Any]) -> tuple[float, Any]:
    t0 = time.perf_counter()
    out = fn()
    return time.perf_counter() - t0, out


def _load() -> str:
    return " ".join(f"{x:.1f}" for x in os.getloadavg())


# -- (a) search ---------------------------------------------------------------------------------------------


def bench_search(rows: int, error_rate: float, reps: int, seed: int) -> list[Row]:
    table = dirty_table(entities=rows // 10, rows_per_entity=10, attributes=3, error_rate=error_rate, seed=seed)
    spec = parse_spec({"constraints": [{"fd": f} for f in table.fds()], "derive_templates": True})
    bound = spec.bind(table.dirty)
    out: list[Row] = []
    programs = []
    searches: dict[str, Callable[[], Any]] = {
        "serial": lambda: search(table.dirty, bound.quality, bound.templates, bound.config),
        # Ray to the end, however small the blocks' share (min_share 0): what 2 workers do here.
        "parallel": lambda: search_parallel(table.dirty, bound.quality, bound.templates, bound.config, workers=2,
                                            min_rows=0, min_share=0.0),
        # As a job runs it: in-process from the probe on if the blocks' searches are too small a share.
        "adaptive": lambda: search_parallel(table.dirty, bound.quality, bound.templates, bound.config, workers=2,
                                            min_rows=0),
    }  # fmt: skip
    for rep in range(reps):
        for mode, run in searches.items():
            load = _load()
            seconds, result = _timed(run)
            programs.append(result.program)
            # Workers can take over at most the blocks' own search time S (it includes the pruner's refit,
            # which stays with the coordinator: an overstatement), overlapped with the coordinator's T - S.
            searching = sum(b.seconds for b in result.blocks) if mode == "serial" else None
            out.append({"part": "a", "what": f"search {rows} rows", "mode": mode, "rep": rep, "seconds": seconds,
                        "block_search_s": searching,
                        "search_share": searching / seconds if searching is not None else None,
                        "ceiling_2_workers": seconds / max(seconds - searching, searching / 2)
                        if searching is not None else None,
                        "workers_from_block": result.workers_from,
                        "blocks": len(result.blocks), "evaluations": result.evaluations,
                        "program_steps": len(result.program), "same_program": result.program == programs[0],
                        "load": load})  # fmt: skip
            print(out[-1], flush=True)
    return out


# -- (b) training round ------------------------------------------------------------------------------------------


_REP_SCHEMA = (
    "CREATE TABLE rep_a AS SELECT g AS k, g % 100 AS v FROM generate_series(1, {n}) AS t(g)",
    "CREATE TABLE rep_b AS SELECT g % {n} AS k, g % 7 AS w FROM generate_series(1, {m}) AS t(g)",
    "ANALYZE rep_a",
    "ANALYZE rep_b",
)


def _per_query_workers(dsn: str, workers: int | None) -> str:
    """The DSN with PostgreSQL's parallel workers per query set (None: the server's own setting). Every
    connection made from it, the Ray actors' included, runs under it."""
    return dsn if workers is None else make_conninfo(dsn, options=f"-c max_parallel_workers_per_gather={workers}")


def _gather_label(workers: int | None) -> str:
    return "the server's parallel query" if workers is None else f"max_parallel_workers_per_gather={workers}"


def bench_training(reps: int, queries: int, n: int, gather_workers: list[int | None]) -> list[Row]:
    """One interleaved serial/parallel series per setting of PostgreSQL's parallel workers per query: with the
    server's default a single plan may already use both of this machine's cores (a parallel scan and hash
    join), which 2 replicas on the same 2 cores cannot improve on; with 0, each plan runs on one core, as a
    query on its own replica machine would have its machine's cores to itself."""
    from rlqopt.connectors.scaleout.replicas import RayReplicas
    from rlqopt.optimizer.api import default_estimator
    from rlqopt.optimizer.context import PlanningContext
    from rlqopt.optimizer.cost_models import get_cost_model
    from rlqopt.optimizer.enumerators import enumerate_plan
    from rlqopt.optimizer.latency import LatencyQuery
    from rlqopt.optimizer.learned import LearnedPlan, query_graph
    from rlqopt.optimizer.training.execution import measure_arms

    class DPccp:  # the round's learned order: DPccp's (what a trained planner returns matters little here)
        def plan(self, ctx: PlanningContext) -> LearnedPlan:
            return LearnedPlan(enumerate_plan("dpccp", ctx, get_cost_model("cm1")).plan, 0.0)

    out: list[Row] = []
    server = get_settings().pg_dsn
    with ExitStack() as stack:
        dsns = []
        for i in range(2):
            dsn = stack.enter_context(scratch_database(server, f"ray_rep{i}"))
            with PostgresConnector(dsn) as conn:
                for statement in _REP_SCHEMA:
                    conn.execute(statement.format(n=n, m=2 * n))
            dsns.append(dsn)
        sqls = [
            f"SELECT count(*) FROM rep_a a, rep_b b WHERE a.k = b.k AND a.v < {10 + 80 * i // max(queries - 1, 1)} "
            f"AND b.w <> {i % 7}"
            for i in range(queries)
        ]
        for workers in gather_workers:
            conns = [PostgresConnector(_per_query_workers(d, workers)) for d in dsns]
            primary = conns[0]
            estimator = default_estimator(primary)
            work = [LatencyQuery(f"q{i}", sql, "postgres",
                                 PlanningContext(query_graph(sql, "postgres", estimator.catalog.columns), estimator))
                    for i, sql in enumerate(sqls)]  # fmt: skip
            pool = RayReplicas([c.dsn for c in conns])
            round_ = partial(measure_arms, primary, work, DPccp(), estimator.catalog.columns, tick=lambda: None,  # type: ignore[arg-type]
                             repeats=2, timeout_s=60.0, timeout_factor=2.0, min_timeout_s=0.05)  # fmt: skip
            reference = None
            for rep in range(reps):
                for mode in ("serial", "parallel"):
                    load = _load()
                    seconds, (samples, runs) = _timed(partial(round_, replicas=pool if mode == "parallel" else None))
                    executed = [(r.query, r.arm) for r in runs]
                    reference = reference or executed
                    out.append({"part": "b", "what": f"training round, {queries} queries x 12 arms, "
                                f"{_gather_label(workers)}", "mode": mode, "rep": rep, "seconds": seconds,
                                "executions": len(runs), "timeouts": sum(r.timed_out for r in runs),
                                "same_plans": executed == reference, "labels": len(samples), "load": load})  # fmt: skip
                    print(out[-1], flush=True)
            pool.close()
            for conn in conns:
                conn.close()
    return out


# -- (c) Ray's costs ---------------------------------------------------------------------------------------------


def _noop(x: int) -> int:
    return x


def bench_overhead(reps: int, seed: int) -> list[Row]:
    from rlqopt.connectors.scaleout.runtime import RayPool

    pool = RayPool(2, 3)
    pool.submit(_noop, 0).result()  # warm: the function exported, workers up
    out: list[Row] = []
    t0 = time.perf_counter()
    for i in range(200):
        pool.submit(_noop, i).result()
    out.append({"part": "c", "what": "no-op task, one at a time (ms per task)", "mode": "ray", "rep": 0,
                "seconds": (time.perf_counter() - t0) / 200 * 1000, "load": _load()})  # fmt: skip
    t0 = time.perf_counter()
    tasks = [pool.submit(_noop, i) for i in range(1000)]
    [t.result() for t in tasks]
    out.append({"part": "c", "what": "no-op task, 1000 in flight (ms per task)", "mode": "ray", "rep": 0,
                "seconds": (time.perf_counter() - t0) / 1000 * 1000, "load": _load()})  # fmt: skip
    tiny = dirty_table(entities=50, rows_per_entity=8, attributes=3, error_rate=0.04, seed=seed)
    bound = parse_spec({"constraints": [{"fd": f} for f in tiny.fds()], "derive_templates": True}).bind(tiny.dirty)
    for rep in range(reps):
        for mode in ("serial", "parallel"):
            load = _load()
            if mode == "serial":
                seconds, _ = _timed(lambda: search(tiny.dirty, bound.quality, bound.templates, bound.config))
            else:
                seconds, _ = _timed(lambda: search_parallel(tiny.dirty, bound.quality, bound.templates, bound.config,
                                                            workers=2, min_rows=0, min_share=0.0))  # fmt: skip
            out.append({"part": "c", "what": f"tiny search job ({len(tiny.dirty)} rows), s", "mode": mode,
                        "rep": rep, "seconds": seconds, "load": load})  # fmt: skip
            print(out[-1], flush=True)
    return out


# -- (d) out of core -------------------------------------------------------------------------------------------


def lineitem_sql(dialect: str, n: int, errors: int) -> list[str]:
    """A lineitem-like table made inside the engine (the process never sees it): suppliers and parts with the
    columns they determine, and `errors` typos per FD at evenly spread rows."""
    step = max(n // max(errors, 1), 1)
    while math.gcd(step, 20000) != 1:  # coprime with the supplier and part counts: each typo in its own group
        step += 1
    lpad = "lpad(CAST(g % 10000 AS VARCHAR), 5, '0')" if dialect == "duckdb" else "lpad((g % 10000)::text, 5, '0')"
    return [
        "DROP TABLE IF EXISTS li",
        f"CREATE TABLE li AS SELECT g AS l_id, g / 4 AS l_orderkey, g % 10000 AS l_suppkey, "
        f"'Supplier#' || {lpad} AS s_name, (g * 7) % 20000 AS l_partkey, "
        f"'Brand#' || CAST(((g * 7) % 20000) % 25 AS VARCHAR) AS p_brand, g % 50 + 1 AS l_quantity, "
        f"CAST((g % 100000) / 100.0 AS DOUBLE PRECISION) AS l_extendedprice FROM generate_series(1, {n}) AS t(g)",
        f"UPDATE li SET s_name = s_name || 'x' WHERE l_id % {step} = 3",
        f"UPDATE li SET p_brand = 'x' || p_brand WHERE l_id % {step} = {step // 2}",
    ]


LINEITEM_SPEC = {"constraints": [{"fd": "l_suppkey ⇒ s_name"}, {"fd": "l_partkey ⇒ p_brand"}], "derive_templates": True}


def _open(engine: str, where: str) -> Connector:
    if engine == "duckdb":
        conn: Connector = DuckDBConnector(where)
        conn.execute("SET memory_limit = '1GB'")
        return conn
    return PostgresConnector(where)


def _peak_rss_mb() -> float:
    """This process's peak resident set: the kernel's VmHWM, which belongs to this process image. getrusage's
    ru_maxrss outlives exec on Linux, so in a child it can report the parent's peak instead of its own."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def large_child(engine: str, where: str, n: int, errors: int, workers: int) -> None:
    """In its own process, so the peak RSS is this cleaning's alone: generate, clean, print one JSON line."""
    conn = _open(engine, where)
    t0 = time.perf_counter()
    for statement in lineitem_sql(engine if engine == "duckdb" else "postgres", n, errors):
        conn.execute(statement)
    generate_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    outcome = clean_large_table(conn, "li", parse_spec(LINEITEM_SPEC), max_rows=1_000_000, bind_rows=100_000,
                                workers=workers)  # fmt: skip
    seconds = time.perf_counter() - t0
    peak_mb = _peak_rss_mb()
    print(json.dumps({
        "rows": outcome.rows, "fetched_rows": outcome.fetched_rows, "generate_s": generate_s, "seconds": seconds,
        "search_s": outcome.search_seconds, "apply_s": outcome.apply_seconds, "peak_rss_mb": peak_mb,
        "program": outcome.program.to_json(), "steps": len(outcome.program),
        "violating_groups_before": sum(c.violating_groups for c in outcome.counts),
        "violating_groups_after": sum(c.violating_groups for c in outcome.violations_after),
    }))  # fmt: skip


def _child(engine: str, where: str, n: int, errors: int, workers: int) -> dict[str, Any]:
    args = [sys.executable, "-m", "rlqopt.bench.scale_out", "--child", engine, where, str(n), str(errors), str(workers)]
    proc = subprocess.run(args, capture_output=True, text=True, check=True)
    return dict(json.loads(proc.stdout.strip().splitlines()[-1]))


def _in_memory_program(engine: str, where: str, n: int, errors: int) -> tuple[Program, pd.DataFrame]:
    """The in-memory search's program on the whole generated `li` table, and that table (the check that the
    pushdown changes nothing); the table is generated here first, as the child will generate it again (the data
    is deterministic)."""
    conn = _open(engine, where)
    for statement in lineitem_sql(engine, n, errors):
        conn.execute(statement)
    df = conn.fetch_df("SELECT * FROM li ORDER BY l_id")
    conn.close()  # the child opens the same database (a DuckDB file takes one writer)
    bound = parse_spec(LINEITEM_SPEC).bind(df)
    from rlqopt.cleaning.optimise import optimise

    return optimise(search(df, bound.quality, bound.templates, bound.config).program, df), df


def _same_program(found: Program, expected: Program, df: pd.DataFrame) -> bool:
    """The same steps (in any order: a sample lists the blocks in another order than the whole table, and the
    steps of different blocks may come out in that order) with the same effect: the same cleaned table."""

    def steps(p: Program) -> list[str]:
        return sorted(json.dumps(step.to_dict(), sort_keys=True, default=str) for step in p.steps)

    same_steps = steps(found) == steps(expected)
    return same_steps and found.apply(df).equals(expected.apply(df))


def bench_large(n: int, sample_rows: int, errors: int, tmp: str) -> list[Row]:
    out: list[Row] = []
    server = get_settings().pg_dsn
    with ExitStack() as stack:
        places = {"postgres": stack.enter_context(scratch_database(server, "ray_large")),
                  "duckdb": os.path.join(tmp, "ray_large.duckdb")}  # fmt: skip
        for engine, where in places.items():
            small_errors = errors * sample_rows // n or 1
            expected, table = _in_memory_program(engine, where, sample_rows, small_errors)
            small = _child(engine, where, sample_rows, small_errors, 0)
            same = _same_program(Program.from_json(small["program"]), expected, table)
            del table
            big = _child(engine, where, n, errors, 0)
            for label, r, check in ((f"{sample_rows} rows", small, same), (f"{n} rows", big, None)):
                out.append({"part": "d", "what": f"out-of-core clean, {engine}, {label}", "mode": "serial",
                            "rep": 0, "seconds": r["seconds"], "rows": r["rows"], "fetched_rows": r["fetched_rows"],
                            "peak_rss_mb": r["peak_rss_mb"], "steps": r["steps"],
                            "violating_groups_before": r["violating_groups_before"],
                            "violating_groups_after": r["violating_groups_after"],
                            "same_program_as_in_memory": check, "generate_s": r["generate_s"],
                            "load": _load()})  # fmt: skip
                print(out[-1], flush=True)
            if engine == "duckdb":
                os.remove(where)
    return out


# -- report ------------------------------------------------------------------------------------------------------


def _speedups(rows: list[Row]) -> list[Row]:
    """Per measured thing and per mode other than serial: the median serial time over that mode's median."""
    out = []
    for what in dict.fromkeys(r["what"] for r in rows if r["part"] in "ab"):
        serial = [r["seconds"] for r in rows if r["what"] == what and r["mode"] == "serial"]
        for mode in dict.fromkeys(r["mode"] for r in rows if r["what"] == what and r["mode"] != "serial"):
            other = [r["seconds"] for r in rows if r["what"] == what and r["mode"] == mode]
            if serial and other:
                a, b = statistics.median(serial), statistics.median(other)
                out.append({"what": what, "mode": mode, "serial_s": a, "mode_s": b, "speedup": a / b, "target": 1.7})
    # The one-core-per-query replicas against the serial round as the server runs it by default.
    default = [r for r in rows if r["part"] == "b" and r["what"].endswith(_gather_label(None))]
    single = [r for r in rows if r["part"] == "b" and r["what"].endswith(_gather_label(0))]
    serial = [r["seconds"] for r in default if r["mode"] == "serial"]
    parallel = [r["seconds"] for r in single if r["mode"] == "parallel"]
    if serial and parallel:
        out.append({"what": f"serial with {_gather_label(None)} vs parallel with {_gather_label(0)}",
                    "mode": "parallel", "serial_s": statistics.median(serial), "mode_s": statistics.median(parallel),
                    "speedup": statistics.median(serial) / statistics.median(parallel), "target": 1.7})  # fmt: skip
    return out


def _md_table(rows: list[Row]) -> list[str]:
    keys = list(dict.fromkeys(k for r in rows for k in r))

    def cell(v: Any) -> str:
        return f"{v:.4g}" if isinstance(v, float) else ("" if v is None else str(v))

    return ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys),
            *("| " + " | ".join(cell(r.get(k)) for k in keys) + " |" for r in rows)]  # fmt: skip


def write(rows: list[Row], ray_start_s: float | None, command: str, name: str = "scale-out") -> None:
    RESULTS.mkdir(parents=True, exist_ok=True)
    keys = list(dict.fromkeys(k for r in rows for k in r))
    with (RESULTS / f"{name}.csv").open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=keys)
        writer.writeheader()
        writer.writerows(rows)
    speedups = _speedups(rows)
    fig, ax = plt.subplots(figsize=(7, 4))
    if speedups:
        ax.bar(range(len(speedups)), [s["speedup"] for s in speedups])
        ax.axhline(1.7, color="red", linestyle="--", label="target 1.7x")
        ax.set_xticks(range(len(speedups)), [f"{s['what']}\n({s['mode']})" for s in speedups], fontsize=6)
        ax.set(ylabel="serial / mode (2 workers)", title="Speed-up with 2 Ray workers (medians, interleaved)")
        ax.legend()
    save_figure(fig, RESULTS / f"{name}.png")
    md = [
        "# Scale-out on Ray",
        "",
        f"Generated by `{command}` ({stamp()}). Machine: {os.cpu_count()} cores, shared with other benches: "
        "each row has the 1-minute load average when it started. Serial and parallel runs alternate.",
        "",
        f"Ray start-up (local, 2 CPUs): {ray_start_s:.1f} s." if ray_start_s is not None else "",
        "",
        "## Speed-ups (medians)",
        "",
        *(_md_table(speedups) if speedups else ["(parts a and b not run)"]),
        "",
        "## Every run",
        "",
        *_md_table(rows),
        "",
        f"![speed-ups]({name}.png)",
    ]
    (RESULTS / f"{name}.md").write_text("\n".join(md) + "\n")
    print(f"wrote {RESULTS / f'{name}.md'}")


def _large(args: argparse.Namespace) -> list[Row]:
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        return bench_large(args.large_rows, args.sample_rows, args.errors, tmp)


def _gather_settings(text: str) -> list[int | None]:
    return [None if part.strip() == "default" else int(part) for part in text.split(",") if part.strip()]


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "--child":
        engine, where, n, errors, workers = argv[1:6]
        large_child(engine, where, int(n), int(errors), int(workers))
        return
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--part", nargs="+", choices=["a", "b", "c", "d"], default=["a", "b", "c", "d"])
    parser.add_argument("--rows", type=int, default=1_000_000, help="(a) table rows")
    parser.add_argument("--error-rate", type=float, default=0.0001, help="(a) share of typo'd cells")
    parser.add_argument(
        "--reps", type=int, default=3, help="(a, b) serial/parallel pairs, default 3 (the medians); (c) runs one more"
    )
    parser.add_argument("--queries", type=int, default=8, help="(b) queries in the round")
    parser.add_argument("--rep-rows", type=int, default=200_000, help="(b) rows of the replicas' smaller table")
    parser.add_argument(
        "--gather-workers", default="default,0",
        help="(b) PostgreSQL's max_parallel_workers_per_gather per series, comma-separated ('default': the server's)",
    )  # fmt: skip
    parser.add_argument("--large-rows", type=int, default=10_000_000, help="(d) rows of the lineitem-like table")
    parser.add_argument("--sample-rows", type=int, default=1_000_000, help="(d) rows of the in-memory check")
    parser.add_argument("--errors", type=int, default=40, help="(d) injected typos per FD in the large table")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--report", default="scale-out", help="docs/results/REPORT.md, .csv, .png")
    args = parser.parse_args(argv)
    rows: list[Row] = []
    ray_start_s = None
    if set(args.part) & {"a", "b", "c"}:
        from rlqopt.connectors.scaleout.runtime import start

        ray_start_s, _ = _timed(lambda: start(2))
    parts: dict[str, Callable[[], list[Row]]] = {
        "c": lambda: bench_overhead(args.reps + 1, args.seed),
        "a": lambda: bench_search(args.rows, args.error_rate, args.reps, args.seed),
        "b": lambda: bench_training(args.reps, args.queries, args.rep_rows, _gather_settings(args.gather_workers)),
        "d": lambda: _large(args),
    }
    for part in [p for p in parts if p in args.part]:  # the report is rewritten after each part
        rows += parts[part]()
        write(rows, ray_start_s, "python -m rlqopt.bench.scale_out " + " ".join(argv), args.report)


if __name__ == "__main__":
    main()
