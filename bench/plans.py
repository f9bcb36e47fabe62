"""Classical enumerators against exhaustive DP: plan cost relative to DPccp, and planning time against relations.

For every query block with at least three relations (JOB on the synthetic
IMDB, TPC-H's 22 templates) and every cost model, each enumerator plans with
the same cardinalities — estimator (a): exact filtered base-table counts
with 1/max(NDV) joins, counted on a DuckDB file the workloads code builds.
Each enumerator gets a fresh planning context, so its time includes its own
cardinality arithmetic but not the base-table counting (done once, up front).

    .venv/bin/python -m rlqopt.bench.plans                   # JOB and TPC-H, every model
    .venv/bin/python -m rlqopt.bench.plans --workload job --cost-model cm1
    rlqopt bench plans --workload job --cost-model cm1       # the same, from the CLI

Writes docs/results/plans-<workload>.md and .csv, plans-<workload>-cost.png
(log relative-cost boxplots per cost model, as the thesis's Figure 5.1) and
plans-<workload>-planning.png (planning time against relations).
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import platform
import statistics
import sys
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import matplotlib
import sqlglot
from rich.console import Console
from rich.progress import Progress, track
from rich.table import Table

from rlqopt.bench.results import RESULTS, save_figure, stamp
from rlqopt.connectors import Connector, Settings
from rlqopt.connectors.duckdb import DuckDBConnector
from rlqopt.connectors.pg_databases import ensure_database
from rlqopt.connectors.postgres import PostgresConnector
from rlqopt.optimizer.cardinality import TextbookEstimator
from rlqopt.optimizer.context import PlanningContext
from rlqopt.optimizer.cost_models import COST_MODELS, get_cost_model
from rlqopt.optimizer.engine_cost import engine_cost
from rlqopt.optimizer.enumerators import ENUMERATORS, enumerate_plan, get_enumerator
from rlqopt.optimizer.graph import QueryGraph
from rlqopt.optimizer.rewrite import find_blocks

matplotlib.use("Agg")
import matplotlib.pyplot as plt

WORKLOADS = ("job", "tpch")
console = Console()


@dataclass(frozen=True)
class Row:
    workload: str
    query: str
    relations: int
    cost_model: str
    enumerator: str
    cost: float
    relative: float
    planning_s: float


@dataclass(frozen=True)
class Summary:
    cost_model: str
    enumerator: str
    queries: int
    geomean: float
    median: float
    worst: float
    planning_median_s: float
    planning_max_s: float


def database(workload: str, sf: float) -> DuckDBConnector:
    """The workload's DuckDB file under data/, generated and loaded by the workloads package when missing."""
    data = Settings().data_dir
    data.mkdir(parents=True, exist_ok=True)
    path = data / f"bench-{workload}-sf{sf:g}.duckdb"
    if path.exists():
        conn = DuckDBConnector(path, read_only=True)  # read-only: other readers may share the file
        if conn.tables():
            return conn
        conn.close()
    console.print(f"building {path} (sf {sf:g}) ...")
    conn = DuckDBConnector(path)
    if workload == "job":
        from rlqopt.workloads.imdb.synth import generate_files, load_imdb_synth

        load_imdb_synth(conn, generate_files(sf, 0, data / f"imdb-synth-sf{sf:g}"), show_progress=True)
    else:
        from rlqopt.workloads.tpch import generate, load_tpch

        load_tpch(conn, generate(sf, data / f"tpch-sf{sf:g}"), show_progress=True)
    return conn


def queries(workload: str) -> dict[str, str]:
    if workload == "job":
        from rlqopt.workloads.job.queries import load_queries

        return load_queries(dialect="duckdb")
    from rlqopt.workloads.tpch import validation_queries

    return {f"q{k}": sql for k, sql in validation_queries("duckdb").items()}


def graphs(sql_by_name: dict[str, str], est: TextbookEstimator, min_relations: int) -> dict[str, QueryGraph]:
    """Every connected block with at least `min_relations` relations, named query[/block]."""
    out: dict[str, QueryGraph] = {}
    for name, sql in sql_by_name.items():
        found = [
            f.block.graph for f in find_blocks(sqlglot.parse_one(sql, read="duckdb"), est.catalog.columns) if f.block
        ]
        kept = [g for g in found if g.n >= min_relations and len(g.components()) == 1]
        for k, graph in enumerate(kept):
            out[name if len(kept) == 1 else f"{name}/{k}"] = graph
    return out


def measure(
    workload: str,
    named: dict[str, QueryGraph],
    est: TextbookEstimator,
    models: Sequence[str],
    enumerators: Sequence[str],
    repeats: int,
) -> list[Row]:
    rows: list[Row] = []
    with Progress(console=console) as progress:
        task = progress.add_task(f"{workload}: planning", total=len(named) * len(models))
        for name, graph in named.items():
            est.prepare(graph)
            for model_name in models:
                model = get_cost_model(model_name)
                results = {}
                for enumerator in ("dpccp", *(e for e in enumerators if e != "dpccp")):
                    runs = [enumerate_plan(enumerator, PlanningContext(graph, est), model) for _ in range(repeats)]
                    results[enumerator] = (runs[0].cost, statistics.median(r.planning_s for r in runs))
                best = results["dpccp"][0]
                for enumerator in enumerators:
                    cost, seconds = results[enumerator]
                    rows.append(Row(workload, name, graph.n, model_name, enumerator, cost, cost / best, seconds))
                progress.advance(task)
    return rows


def engine_rows(
    workload: str, named: dict[str, QueryGraph], est: TextbookEstimator, enumerators: Sequence[str], pg: Connector
) -> list[Row]:
    """PostgreSQL's EXPLAIN cost of each enumerator's C_out plan, forced, relative to DPccp's plan.

    No enumerator optimises the engine's cost (it is not a sum over joins), so this asks how the plans
    chosen on estimator (a) look to the engine's own cost model; a ratio below 1 means PostgreSQL
    prices that plan cheaper than the C_out optimum.
    """
    rows: list[Row] = []
    model = get_cost_model("cout")
    for name, graph in track(list(named.items()), description=f"{workload}: engine cost", console=console):
        plans = {e: enumerate_plan(e, PlanningContext(graph, est), model) for e in enumerators}
        costs = {e: engine_cost(r.plan, graph, pg) for e, r in plans.items()}
        for e in enumerators:
            rows.append(
                Row(workload, name, graph.n, "engine", e, costs[e], costs[e] / costs["dpccp"], plans[e].planning_s)
            )
    return rows


def postgres_database(workload: str, sf: float, server_dsn: str) -> PostgresConnector:
    """A database on `server_dsn` holding the workload at `sf`, created and loaded when missing."""
    name = f"rlqopt_bench_{workload}_sf{sf:g}".replace(".", "_")
    conn = PostgresConnector(ensure_database(server_dsn, name))
    if not conn.tables():
        data = Settings().data_dir
        console.print(f"loading {workload} sf {sf:g} into PostgreSQL database {name} ...")
        if workload == "job":
            from rlqopt.workloads.imdb.synth import generate_files, load_imdb_synth

            load_imdb_synth(conn, generate_files(sf, 0, data / f"imdb-synth-sf{sf:g}"), show_progress=True)
        else:
            from rlqopt.workloads.tpch import generate, load_tpch

            load_tpch(conn, generate(sf, data / f"tpch-sf{sf:g}"), show_progress=True)
    return conn


def summarise(rows: list[Row]) -> list[Summary]:
    groups: dict[tuple[str, str], list[Row]] = defaultdict(list)
    for r in rows:
        groups[(r.cost_model, r.enumerator)].append(r)
    out = []
    for (model, enumerator), group in groups.items():
        rel = [r.relative for r in group]
        secs = [r.planning_s for r in group]
        out.append(
            Summary(
                model,
                enumerator,
                len(group),
                math.exp(statistics.fmean(math.log(x) for x in rel)),
                statistics.median(rel),
                max(rel),
                statistics.median(secs),
                max(secs),
            )
        )
    return out


def planning_by_relations(rows: list[Row]) -> dict[str, dict[int, float]]:
    """Median planning seconds per enumerator and relation count (all cost models pooled)."""
    cells: dict[str, dict[int, list[float]]] = defaultdict(lambda: defaultdict(list))
    for r in rows:
        if r.cost_model != "engine":  # those rows repeat the C_out runs
            cells[r.enumerator][r.relations].append(r.planning_s)
    return {e: {n: statistics.median(v) for n, v in sorted(by_n.items())} for e, by_n in cells.items()}


def plot(workload: str, rows: list[Row], models: Sequence[str], enumerators: Sequence[str], out: Path) -> list[Path]:
    cost_png = out / f"plans-{workload}-cost.png"
    fig, axes = plt.subplots(1, len(models), figsize=(4.2 * len(models), 4.2), squeeze=False, sharey=True)
    others = [e for e in enumerators if e != "dpccp"]
    for ax, model in zip(axes[0], models, strict=True):
        data = [[r.relative for r in rows if r.cost_model == model and r.enumerator == e] for e in others]
        ax.boxplot(data, tick_labels=others, whis=(0, 100))
        ax.set_yscale("log")
        ax.set_title(model.upper())
        ax.tick_params(axis="x", rotation=60)
        ax.axhline(1.0, color="grey", lw=0.8, ls="--")
    axes[0][0].set_ylabel("plan cost / DPccp cost (log)")
    fig.suptitle(f"{workload.upper()}: cost relative to exhaustive DP (whiskers: min-max)")
    save_figure(fig, cost_png)

    time_png = out / f"plans-{workload}-planning.png"
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for enumerator, by_n in planning_by_relations(rows).items():
        ax.plot(list(by_n), [s * 1000 for s in by_n.values()], marker="o", label=enumerator)
    ax.set_yscale("log")
    ax.set_xlabel("relations in the query")
    ax.set_ylabel("median planning time (ms, log)")
    ax.set_title(f"{workload.upper()}: planning time against relations")
    ax.legend(ncol=2, fontsize=8)
    save_figure(fig, time_png)
    return [cost_png, time_png]


def report(
    workload: str, rows: list[Row], summary: list[Summary], argv: Sequence[str], sf: float, out: Path, repeats: int
) -> Path:
    by_n = planning_by_relations(rows)
    sizes = sorted({r.relations for r in rows})
    lines = [
        f"# Plans: classical enumerators vs exhaustive DP on {workload.upper()}",
        "",
        f"Command: `{' '.join(['.venv/bin/python -m rlqopt.bench.plans', *argv])}`",
        "",
        f"- Data: {'synthetic IMDB' if workload == 'job' else 'TPC-H'} at sf {sf:g} in DuckDB (built by `workloads`).",
        "- Cardinalities: estimator (a), exact filtered base-table counts with 1/max(NDV) join selectivity.",
        f"- {len({r.query for r in rows})} query blocks with ≥ 3 relations; relations {sizes[0]}–{sizes[-1]}.",
        "- Relative cost = the enumerator's plan cost / DPccp's (the exhaustive bushy optimum), per cost model.",
        f"- Planning time: wall time of the search, median of {repeats} run(s) per cell, one fresh planning "
        "context per run; base counts fetched before.",
        *(
            [
                "- `engine` rows: PostgreSQL's EXPLAIN total cost of each enumerator's C_out plan with the join order "
                "forced, relative to the DPccp C_out plan's. No enumerator optimises that cost, so ratios below 1 "
                "occur: the engine prices some plan cheaper than the C_out optimum."
            ]
            if any(r.cost_model == "engine" for r in rows)
            else []
        ),
        f"- Measured: {stamp()}; {os.cpu_count()} cores, Python {platform.python_version()}.",
        "",
        "## Relative cost",
        "",
        "| cost model | enumerator | queries | geo-mean | median | max | median planning ms | max planning ms |",
        "|---|---|---:|---:|---:|---:|---:|---:|",
    ]
    for s in sorted(summary, key=lambda s: (s.cost_model, s.enumerator)):
        lines.append(
            f"| {s.cost_model} | {s.enumerator} | {s.queries} | {s.geomean:.3f} | {s.median:.3f} | {s.worst:.3f} | "
            f"{s.planning_median_s * 1000:.2f} | {s.planning_max_s * 1000:.1f} |"
        )
    lines += [
        "",
        "## Median planning time (ms) by number of relations, all cost models pooled",
        "",
        "| enumerator | " + " | ".join(str(n) for n in sizes) + " |",
        "|---|" + "---:|" * len(sizes),
    ]
    for enumerator, cells in by_n.items():
        lines.append(
            f"| {enumerator} | " + " | ".join(f"{cells[n] * 1000:.2f}" if n in cells else "" for n in sizes) + " |"
        )
    lines += [
        "",
        f"![relative cost](plans-{workload}-cost.png)",
        "",
        f"![planning time](plans-{workload}-planning.png)",
        "",
        f"Raw rows: `plans-{workload}.csv`.",
        "",
    ]
    path = out / f"plans-{workload}.md"
    path.write_text("\n".join(lines))
    return path


def print_summary(workload: str, summary: list[Summary]) -> None:
    table = Table(title=f"{workload.upper()}: cost relative to DPccp")
    for col in ("model", "enumerator", "n", "geo-mean", "median", "max", "median ms"):
        table.add_column(col, justify="right" if col not in ("model", "enumerator") else "left")
    for s in sorted(summary, key=lambda s: (s.cost_model, s.enumerator)):
        table.add_row(
            s.cost_model,
            s.enumerator,
            str(s.queries),
            f"{s.geomean:.3f}",
            f"{s.median:.3f}",
            f"{s.worst:.3f}",
            f"{s.planning_median_s * 1000:.2f}",
        )
    console.print(table)


def run(
    workload: str,
    *,
    models: Sequence[str],
    enumerators: Sequence[str],
    sf: float,
    repeats: int,
    limit: int | None,
    out: Path,
    argv: Sequence[str],
    pg_dsn: str | None = None,
) -> list[Summary]:
    for name in enumerators:
        get_enumerator(name)
    conn = database(workload, sf)
    try:
        est = TextbookEstimator(conn)
        sql_by_name = queries(workload)
        if limit:
            sql_by_name = dict(list(sql_by_name.items())[:limit])
        named = graphs(sql_by_name, est, min_relations=3)
        rows = measure(workload, named, est, models, enumerators, repeats)
        if pg_dsn:
            pg = postgres_database(workload, sf, pg_dsn)
            try:
                rows += engine_rows(workload, named, est, enumerators, pg)
            finally:
                pg.close()
    finally:
        conn.close()
    out.mkdir(parents=True, exist_ok=True)
    with (out / f"plans-{workload}.csv").open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(Row.__dataclass_fields__))
        writer.writeheader()
        writer.writerows(asdict(r) for r in rows)
    summary = summarise(rows)
    plot(workload, rows, [*models, "engine"] if pg_dsn else models, enumerators, out)
    path = report(workload, rows, summary, argv, sf, out, repeats)
    print_summary(workload, summary)
    console.print(f"wrote {path} and its CSV/PNG")
    return summary


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--workload", choices=[*WORKLOADS, "all"], default="all")
    parser.add_argument("--cost-model", action="append", choices=sorted(COST_MODELS), help="repeatable; default all")
    parser.add_argument("--enumerator", action="append", choices=list(ENUMERATORS), help="repeatable; default all")
    parser.add_argument("--sf", type=float, default=0.01, help="scale factor of both data sets")
    parser.add_argument(
        "--repeats", type=int, default=3, help="planning runs per cell (default 3); the median time is kept"
    )
    parser.add_argument("--limit", type=int, default=None, help="only the first N queries (a quick look)")
    parser.add_argument("--out", type=Path, default=RESULTS)
    parser.add_argument(
        "--pg-dsn",
        default=None,
        help="a PostgreSQL server DSN: also price each enumerator's C_out plan with PostgreSQL's EXPLAIN cost",
    )
    args = parser.parse_args(argv)
    models = args.cost_model or ["cm1", "cm2", "cm3", "cout"]
    enumerators = args.enumerator or list(ENUMERATORS)
    if "dpccp" not in enumerators:
        enumerators = ["dpccp", *enumerators]
    for workload in WORKLOADS if args.workload == "all" else (args.workload,):
        run(
            workload,
            models=models,
            enumerators=enumerators,
            sf=args.sf,
            repeats=max(1, args.repeats),
            limit=args.limit,
            out=args.out,
            argv=argv,
            pg_dsn=args.pg_dsn,
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
