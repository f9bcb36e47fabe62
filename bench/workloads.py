"""Workload report: TPC-H and the synthetic IMDB (JOB) on PostgreSQL and DuckDB with their native optimizers.

    .venv/bin/python -m rlqopt.bench.workloads                # TPC-H sf 0.1; IMDB sf 0.01, 0.05, 0.1 (about 15 minutes)
    .venv/bin/python -m rlqopt.bench.workloads --tpch-sf 0.01 --imdb-sf 0.005 --orders 3 --spread-sf

What is timed, and nothing else:
  * generation: `tpch.generate` (tpchgen-cli plus the Parquet rewrite) and `synth.generate` + `synth.write`;
  * loading: per table, CREATE TABLE + the Parquet load; then keys/indexes and ANALYZE (the `LoadReport`);
  * query latency: `Connector.run_timed` (execute and fetch every row), median of `--repeats` runs after one
    warm-up run, on a warm engine;
  * join-order spread: for `--sample` JOB queries, the native plan against `--orders` random valid left-deep
    orders (explicit JOINs the engine may not reorder, via `run_with_join_order`), each the faster of two runs,
    against the native plan's fastest of `--repeats` (at least two) runs after a warm-up; a run past `--timeout`
    is cancelled and counts as the timeout (marked in the CSV), so the slowdowns it reports are lower bounds;
  * the same spread again, for the same sampled queries with `--spread-orders` random orders, on larger
    synthetic IMDBs (each `--spread-sf`, its own database on each engine, loaded after the previous one is
    dropped): the gap between index nested-loop plans and whole fact-table scans grows with the tables.

Writes docs/results/workloads.md, workloads-tables.csv, workloads-queries.csv, workloads-join-orders.csv (one
row per run, with its sf), workloads-join-orders.png and one workloads-join-orders-sf<sf>.png per `--spread-sf`.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from pathlib import Path

import matplotlib
import numpy as np
import pandas as pd
from rich.console import Console
from rich.progress import track
from rich.table import Table

from rlqopt.bench.results import RESULTS, save_figure, stamp
from rlqopt.connectors import Connector, QueryTimeout, Settings
from rlqopt.connectors.duckdb import DuckDBConnector
from rlqopt.connectors.pg_databases import scratch_database
from rlqopt.connectors.postgres import PostgresConnector
from rlqopt.workloads import tpch
from rlqopt.workloads.imdb import synth
from rlqopt.workloads.job import load_queries
from rlqopt.workloads.job.orders import join_graph, random_order, with_join_order
from rlqopt.workloads.loading import LoadReport

matplotlib.use("Agg")
import matplotlib.pyplot as plt

console = Console()


@dataclass(frozen=True)
class QueryRun:
    workload: str
    engine: str
    query: str
    rows: int
    first_value_null: bool
    median_s: float


@dataclass(frozen=True)
class OrderRun:
    sf: float
    engine: str
    query: str
    plan: str  # "native" or "random-<i>"
    seconds: float
    timed_out: bool


@contextmanager
def postgres_database(server_dsn: str) -> Iterator[PostgresConnector]:
    """A PostgresConnector on a database created for this run and dropped after it."""
    with scratch_database(server_dsn, "bench") as dsn:
        pg = PostgresConnector(dsn)
        try:
            yield pg
        finally:
            pg.close()


def timed_query(conn: Connector, text: str, repeats: int, timeout_s: float) -> tuple[int, bool, float]:
    """(rows, whether the first value is NULL, median seconds) after one warm-up run."""
    first = conn.fetch(text)
    null = not first.rows or first.rows[0][0] is None
    times = [conn.run_timed(text, timeout_s).seconds for _ in range(repeats)]
    return len(first.rows), null, statistics.median(times)


def run_queries(
    workload: str, conn: Connector, queries: dict[str, str], repeats: int, timeout_s: float
) -> list[QueryRun]:
    out = []
    for name, text in track(queries.items(), description=f"{workload} on {conn.dialect}", console=console):
        rows, null, seconds = timed_query(conn, text, repeats, timeout_s)
        out.append(QueryRun(workload, conn.dialect, name, rows, null, seconds))
    return out


RUNS_PER_ORDER = 2  # the faster run counts, so a one-off stall of the shared machine does not pass for a bad order


def forced_seconds(conn: Connector, sql_text: str, timeout_s: float) -> float | None:
    """The fastest of `RUNS_PER_ORDER` runs of a forced join order, or None when its first run timed out."""
    best = None
    for _ in range(RUNS_PER_ORDER):
        start = time.perf_counter()
        try:
            conn.run_with_join_order(sql_text, timeout_s)
        except QueryTimeout:
            break
        seconds = time.perf_counter() - start
        best = seconds if best is None else min(best, seconds)
    return best


def join_order_spread(
    conn: Connector, sf: float, names: list[str], orders: int, repeats: int, timeout_s: float, seed: int
) -> list[OrderRun]:
    """The native plan and `orders` random left-deep orders for each of `names` on `conn`, loaded at `sf`."""
    postgres_text = load_queries()
    native_text = load_queries(dialect=conn.dialect)
    rng = np.random.default_rng(seed)
    out = []
    for name in track(names, description=f"join orders on {conn.dialect}", console=console):
        conn.fetch(native_text[name])  # warm-up
        native = min(conn.run_timed(native_text[name], timeout_s).seconds for _ in range(max(repeats, RUNS_PER_ORDER)))
        out.append(OrderRun(sf, conn.dialect, name, "native", native, False))
        graph = join_graph(postgres_text[name])
        for i in range(orders):
            seconds = forced_seconds(conn, with_join_order(graph, random_order(graph, rng), conn.dialect), timeout_s)
            out.append(OrderRun(sf, conn.dialect, name, f"random-{i}", timeout_s if seconds is None else seconds,
                                seconds is None))  # fmt: skip
    return out


def table_rows(workload: str, sf: float, report: LoadReport) -> list[dict[str, object]]:
    rows: list[dict[str, object]] = [
        {"workload": workload, "sf": sf, "engine": report.engine, "table": t.table, "rows": t.rows, "load_s": t.seconds}
        for t in report.tables
    ]
    rows.append(
        {
            "workload": workload,
            "sf": sf,
            "engine": report.engine,
            "table": "(keys, indexes, ANALYZE)",
            "rows": sum(t.rows for t in report.tables),
            "load_s": report.keys_indexes_seconds + report.analyze_seconds,
        }
    )
    return rows


@dataclass(frozen=True)
class Spread:
    """One query's native plan against its random join orders on one engine at one scale factor (seconds;
    timeouts at the limit)."""

    sf: float
    engine: str
    query: str
    native_s: float
    best_s: float
    median_s: float
    worst_s: float
    timeouts: int

    @property
    def median_x(self) -> float:
        return self.median_s / self.native_s

    @property
    def worst_x(self) -> float:
        return self.worst_s / self.native_s


def times(ratio: float) -> str:
    """A slowdown as text: one decimal below 10x, whole numbers above."""
    return f"{ratio:.1f}x" if ratio < 10 else f"{ratio:.0f}x"


def spread_summary(spread: pd.DataFrame) -> list[Spread]:
    out = []
    for (_, engine, name), part in spread.groupby(["sf", "engine", "query"], sort=False):
        rand = part[part["plan"] != "native"]["seconds"]
        native = float(part[part["plan"] == "native"]["seconds"].iloc[0])
        out.append(
            Spread(float(part["sf"].iloc[0]), str(engine), str(name), native, float(rand.min()), float(rand.median()),
                   float(rand.max()), int(part["timed_out"].sum()))
        )  # fmt: skip
    return out


def plot_spread(spread: pd.DataFrame, path: Path) -> None:
    """One panel per engine for the runs of one scale factor."""
    sf = float(spread["sf"].iloc[0])
    engines = sorted(spread["engine"].unique())
    fig, axes = plt.subplots(1, len(engines), figsize=(6 * len(engines), 4.5), squeeze=False)
    for ax, engine in zip(axes[0], engines, strict=True):
        part = spread[spread["engine"] == engine]
        names = list(dict.fromkeys(part["query"]))
        for x, name in enumerate(names):
            q = part[part["query"] == name]
            native = float(q[q["plan"] == "native"]["seconds"].iloc[0]) * 1000
            rand = q[q["plan"] != "native"]
            kinds = ((False, "o", "random valid order"), (True, "x", "timed out (counted as the limit)"))
            for timed_out, marker, text in kinds:
                runs = rand[rand["timed_out"] == timed_out]
                if len(runs):
                    ax.scatter([x] * len(runs), runs["seconds"] * 1000, color="tab:orange", alpha=0.7, s=18,
                               marker=marker, label=text)  # fmt: skip
            ax.scatter([x], [native], color="tab:blue", marker="_", s=300, label="native optimizer")
            ax.plot([x - 0.3, x + 0.3], [native * 100] * 2, color="tab:gray", linestyle=":", label="100x native")
        ax.set_yscale("log")
        ax.set_xticks(range(len(names)), names, rotation=45)
        ax.set_ylabel("latency (ms, log scale)")
        ax.set_title(f"JOB on synthetic IMDB sf {sf:g}: {engine}")
        legend = dict(zip(*reversed(ax.get_legend_handles_labels()), strict=True))  # each label once
        ax.legend(legend.values(), legend.keys(), loc="upper left", fontsize=8)
    save_figure(fig, path)


def markdown(
    args: argparse.Namespace,
    generation: dict[str, float],
    tables: pd.DataFrame,
    queries: pd.DataFrame,
    spread: pd.DataFrame,
    loads: dict[str, tuple[float, ...]],
) -> str:
    load_text = "; ".join(f"{when}: {', '.join(f'{x:.1f}' for x in load)}" for when, load in loads.items())
    lines = [
        "# Workload report",
        "",
        f"Measured: {stamp()}.",
        "",
        "Produced by `.venv/bin/python -m rlqopt.bench.workloads "
        f"--tpch-sf {args.tpch_sf:g} --imdb-sf {args.imdb_sf:g} --seed {args.seed} --sample {args.sample} "
        f"--orders {args.orders} --repeats {args.repeats} --timeout {args.timeout:g} "
        f"--spread-sf {' '.join(f'{sf:g}' for sf in args.spread_sf)} --spread-orders {args.spread_orders}` "
        f"on a shared {os.cpu_count()}-core machine (timings are noisy to "
        "tens of percent; compare orders of magnitude). Latency is execute + fetch, median of "
        f"{args.repeats} runs after a warm-up. Load average (1/5/15 min) {load_text}.",
        "",
        "## Generation",
        "",
        "| data | seconds |",
        "|---|---:|",
        *[f"| {k} | {v:.1f} |" for k, v in generation.items()],
        "",
        "## Rows and load time per table",
        "",
    ]
    for (workload, engine), part in tables.groupby(["workload", "engine"], sort=False):
        total = part["load_s"].sum()
        lines += [
            f"**{workload} on {engine}**: {total:.1f} s in all",
            "",
            "| table | rows | load s |",
            "|---|---:|---:|",
        ]
        lines += [f"| {r.table} | {r.rows:,} | {r.load_s:.2f} |" for r in part.itertuples()]
        lines.append("")
    lines += ["## Queries with the native optimizers", ""]
    for workload in [str(w) for w in dict.fromkeys(queries["workload"])]:
        part = queries[queries["workload"] == workload]
        wide = part.pivot(index="query", columns="engine", values=["rows", "median_s", "first_value_null"])
        order = list(dict.fromkeys(part["query"]))
        wide = wide.loc[order]
        engines = sorted(part["engine"].unique())
        summary = []
        for engine in engines:
            e = part[part["engine"] == engine]
            text = f"{engine}: total {e['median_s'].sum():.2f} s, median {e['median_s'].median() * 1000:.1f} ms"
            if workload.startswith("JOB"):
                nonempty = int((~e["first_value_null"]).sum())
                text += f", **{nonempty}/{len(e)} non-empty ({nonempty / len(e):.0%})**"
            summary.append(text)
        lines += [f"### {workload}", "", "; ".join(summary), ""]
        header = " | ".join(f"{e} rows | {e} ms" for e in engines)
        lines += [f"| query | {header} |", "|---|" + "---:|" * (2 * len(engines))]
        for name in order:
            cells = []
            for e in engines:
                rows = int(wide.loc[name, ("rows", e)])
                empty = bool(wide.loc[name, ("first_value_null", e)])
                cells += [
                    "empty" if empty and workload.startswith("JOB") else f"{rows}",
                    f"{wide.loc[name, ('median_s', e)] * 1000:.1f}",
                ]
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
        lines.append("")
    for sf in dict.fromkeys(spread["sf"]):
        lines += spread_section(args, spread[spread["sf"] == sf], float(sf))
    return "\n".join(lines)


def spread_png(args: argparse.Namespace, sf: float) -> str:
    """The plot's file name: the main IMDB scale keeps the report's first name, a larger one names its sf."""
    if sf == args.imdb_sf:
        return "workloads-join-orders.png"
    return f"workloads-join-orders-sf{sf:g}.png".replace(".", "_", 1)


def spread_section(args: argparse.Namespace, spread: pd.DataFrame, sf: float) -> list[str]:
    """The report's join-order section for the runs at one scale factor: how they were measured, the 10x/100x
    counts per engine, the plot and the per-query table."""
    spreads = spread_summary(spread)
    orders = args.orders if sf == args.imdb_sf else args.spread_orders
    if sf == args.imdb_sf:
        lines = [
            f"## Join order matters: sf {sf:g}",
            "",
            f"For {args.sample} JOB queries (a seeded sample of the non-empty ones), the native plan against "
            f"{orders} random valid left-deep join orders (no cross products), forced with explicit JOINs "
            "(PostgreSQL: `join_collapse_limit = 1`; DuckDB: join-order optimizer disabled). PostgreSQL still "
            "picks the join operator of each step. Each time is the fastest of repeated runs (each random order "
            f"twice, the native plan {max(args.repeats, RUNS_PER_ORDER)} times after a warm-up, right before its "
            "random orders), so that a one-off stall of the shared machine does not pass for a bad order. A run "
            f"past {args.timeout:g} s is cancelled and **counted as {args.timeout:g} s**, so a slowdown with "
            "timeouts is a lower bound.",
            "",
        ]
    else:
        lines = [
            f"## Join order matters: sf {sf:g}",
            "",
            f"The same {args.sample} queries on a larger synthetic IMDB at sf {sf:g} ({sf / args.imdb_sf:g}x the "
            f"rows of sf {args.imdb_sf:g}: the same generator and seed, loaded into its own database on each "
            "engine after the previous scale's were dropped; rows per table above), the native plan "
            f"against {orders} random valid left-deep orders each, measured as in the sf {args.imdb_sf:g} "
            f"section. Again a run past {args.timeout:g} s is cancelled and **counted as {args.timeout:g} s**: "
            "a slowdown marked + is a lower bound.",
            "",
        ]
    for engine in dict.fromkeys(r.engine for r in spreads):
        mine = [r for r in spreads if r.engine == engine]
        lines += [
            f"**{engine}**: the worst random order is ≥ 10x slower than the native plan on "
            f"{sum(r.worst_x >= 10 for r in mine)}/{len(mine)} queries and ≥ 100x on "
            f"{sum(r.worst_x >= 100 for r in mine)}/{len(mine)}; the median random order is ≥ 10x slower on "
            f"{sum(r.median_x >= 10 for r in mine)}/{len(mine)}; the best random order beats the native plan on "
            f"{sum(r.best_s < r.native_s for r in mine)}/{len(mine)}; {sum(r.timeouts for r in mine)} of "
            f"{orders * len(mine)} random runs timed out.",
            "",
        ]
    lines += [
        f"![latency spread at sf {sf:g}]({spread_png(args, sf)})",
        "",
        "| engine | query | native ms | best random ms | median random ms | worst random ms | median / native "
        "| worst / native | timeouts |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in spreads:
        lines.append(
            f"| {r.engine} | {r.query} | {r.native_s * 1000:.1f} | {r.best_s * 1000:.1f} | {r.median_s * 1000:.1f} | "
            f"{r.worst_s * 1000:.1f} | {times(r.median_x)} | {times(r.worst_x)}{'+' if r.timeouts else ''} | "
            f"{r.timeouts} |"
        )
    lines.append("")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tpch-sf", type=float, default=0.1)
    parser.add_argument("--imdb-sf", type=float, default=0.01)
    parser.add_argument("--gen-sf", type=float, default=0.1, help="scale at which synthetic-IMDB generation is timed")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--sample", type=int, default=10)
    parser.add_argument("--orders", type=int, default=16, help="random join orders per sampled JOB query")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--timeout", type=float, default=10.0, help="seconds; a longer run counts as this")
    parser.add_argument("--spread-sf", type=float, nargs="*", default=[0.05, 0.1],
                        help="larger IMDB scales for the join-order spread alone (none: only --imdb-sf)")  # fmt: skip
    parser.add_argument(
        "--spread-orders", type=int, help="random join orders per query at --spread-sf (default: --orders)"
    )
    args = parser.parse_args()
    if args.spread_orders is None:
        args.spread_orders = args.orders
    if args.imdb_sf in args.spread_sf or len(set(args.spread_sf)) < len(args.spread_sf):
        parser.error("each --spread-sf must be new: not --imdb-sf, not given twice")
    settings = Settings()
    loads: dict[str, tuple[float, ...]] = {"at the start": os.getloadavg()}
    generation: dict[str, float] = {}
    table_records: list[dict[str, object]] = []
    query_runs: list[QueryRun] = []
    order_runs: list[OrderRun] = []
    with tempfile.TemporaryDirectory(prefix="rlqopt-bench-") as tmp_name:
        tmp = Path(tmp_name)
        start = time.perf_counter()
        synth.write(synth.generate(args.gen_sf, args.seed), tmp / "imdb-gen")
        generation[f"synthetic IMDB sf {args.gen_sf:g} (generate + write Parquet)"] = time.perf_counter() - start
        start = time.perf_counter()
        tpch_files = tpch.generate(args.tpch_sf, tmp / "tpch")
        generation[f"TPC-H sf {args.tpch_sf:g} (tpchgen-cli + Parquet rewrite)"] = time.perf_counter() - start
        start = time.perf_counter()
        imdb_files = synth.write(synth.generate(args.imdb_sf, args.seed), tmp / "imdb")
        generation[f"synthetic IMDB sf {args.imdb_sf:g}"] = time.perf_counter() - start

        job = load_queries()
        sample: list[str] = []
        with postgres_database(settings.pg_dsn) as pg, DuckDBConnector(tmp / "bench.duckdb") as duck:
            for conn in (duck, pg):
                report = tpch.load_tpch(conn, tpch_files)
                table_records += table_rows(f"TPC-H sf {args.tpch_sf:g}", args.tpch_sf, report)
                texts = {f"Q{n}": q for n, q in tpch.validation_queries(conn.dialect, args.tpch_sf).items()}
                query_runs += run_queries(f"TPC-H sf {args.tpch_sf:g}", conn, texts, args.repeats, args.timeout)
            for conn in (duck, pg):
                report = synth.load_imdb_synth(conn, imdb_files)
                table_records += table_rows(f"synthetic IMDB sf {args.imdb_sf:g}", args.imdb_sf, report)
                texts = load_queries(dialect=conn.dialect)
                query_runs += run_queries(f"JOB sf {args.imdb_sf:g}", conn, texts, args.repeats, args.timeout)
            nonempty = [
                r.query
                for r in query_runs
                if r.engine == "postgres" and r.workload.startswith("JOB") and not r.first_value_null
            ]
            sample = sorted(np.random.default_rng(args.seed).choice(nonempty, args.sample, replace=False).tolist(),
                            key=list(job).index)  # fmt: skip
            for conn in (duck, pg):
                order_runs += join_order_spread(conn, args.imdb_sf, sample, args.orders, args.repeats, args.timeout,
                                                args.seed)  # fmt: skip
        for sf in args.spread_sf:
            loads[f"before the sf {sf:g} spread"] = os.getloadavg()
            start = time.perf_counter()
            spread_files = synth.write(synth.generate(sf, args.seed), tmp / f"imdb-spread-{sf:g}")
            generation[f"synthetic IMDB sf {sf:g} (join-order spread only)"] = time.perf_counter() - start
            with postgres_database(settings.pg_dsn) as pg, DuckDBConnector(tmp / f"spread-{sf:g}.duckdb") as duck:
                for conn in (duck, pg):
                    report = synth.load_imdb_synth(conn, spread_files)
                    table_records += table_rows(f"synthetic IMDB sf {sf:g}", sf, report)
                    order_runs += join_order_spread(conn, sf, sample, args.spread_orders, args.repeats, args.timeout,
                                                    args.seed)  # fmt: skip
    loads["when written"] = os.getloadavg()

    RESULTS.mkdir(parents=True, exist_ok=True)
    tables = pd.DataFrame(table_records)
    queries = pd.DataFrame([asdict(r) for r in query_runs])
    spread = pd.DataFrame([asdict(r) for r in order_runs])
    tables.to_csv(RESULTS / "workloads-tables.csv", index=False)
    queries.to_csv(RESULTS / "workloads-queries.csv", index=False)
    spread.to_csv(RESULTS / "workloads-join-orders.csv", index=False)
    for sf in dict.fromkeys(spread["sf"]):
        plot_spread(spread[spread["sf"] == sf], RESULTS / spread_png(args, float(sf)))
    (RESULTS / "workloads.md").write_text(markdown(args, generation, tables, queries, spread, loads))

    summary = Table("workload", "engine", "queries", "non-empty", "total s", title="workload report")
    for (workload, engine), part in queries.groupby(["workload", "engine"], sort=False):
        summary.add_row(
            str(workload),
            str(engine),
            str(len(part)),
            str(int((~part["first_value_null"]).sum())),
            f"{part['median_s'].sum():.2f}",
        )
    console.print(summary)
    spread_table = Table(
        "sf",
        "engine",
        "query",
        "native ms",
        "median random ms",
        "worst random ms",
        "worst / native",
        "timeouts",
        title=f"join-order spread (a timeout counts as {args.timeout:g} s)",
    )
    for r in spread_summary(spread):
        spread_table.add_row(
            f"{r.sf:g}", str(r.engine), str(r.query), f"{r.native_s * 1000:.1f}", f"{r.median_s * 1000:.1f}",
            f"{r.worst_s * 1000:.1f}", times(r.worst_x), str(r.timeouts),
        )  # fmt: skip
    console.print(spread_table)
    console.print(f"wrote {RESULTS / 'workloads.md'}")


if __name__ == "__main__":
    main()
