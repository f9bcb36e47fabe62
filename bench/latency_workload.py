"""The learned optimizer on workloads by measured latency on PostgreSQL: the oracle, held-out folds, the guard.

Workloads: ``job`` (the 113 JOB queries on the synthetic IMDB at ``--job-sf``) and ``generated`` (a random
user schema with skewed, correlated data and its join queries, `workloads.generated`, seed ``--gen-seed``),
plus TPC-H at ``--tpch-sf`` for the ``tpch`` part. Parts (``--parts``, all by default):

* ``oracle``: per query the best of native, DPccp forced and ``--random-orders`` random valid orders, each
  under every hint set (`bench.latency_oracle`): how much saving there is to find.
* ``cv``: 4-fold cross-validation over templates (JOB: its committed folds). Each fold trains with objective
  latency (`optimizer.training`: cardinality correction from EXPLAIN ANALYZE, cost-model pre-training,
  latency fine-tuning, the hint-set arm model) on 3 folds and serves the 4th: native and the model's chosen
  arm, ``--repeats`` interleaved runs each, medians. Executions are shared across folds (`RunCache`, kept in
  ``--cache-dir``), as a user's measured plans are.
* ``guard``: a model trained on the whole workload (split none) behind the proxy with the guard on; the
  workload replayed ``--passes`` times, each query run directly (native) and through the proxy in turn.
* ``tpch``: trained on 2 parameter sets per template, then 22 templates x 5 fresh parameter sets replayed
  through the guard ``--tpch-passes`` times.
* ``planning``: planning time by relation count: the model's hybrid planner, DPccp and left-deep DP, with the
  cost of the hybrid's and left-deep DP's plans over DPccp's.

    .venv/bin/python -m rlqopt.bench.latency_workload --pg-dsn postgresql://postgres@127.0.0.1:5432/postgres
    .venv/bin/python -m rlqopt.bench.latency_workload --parts oracle,cv --workloads job   # one workload, two parts

Each part's measurements are kept in ``--cache-dir`` with their stamp (commit, load, command), and the report
is written from every part measured so far (``--parts ''`` writes it without measuring):
docs/results/latency-workload.{md,csv,png}. Every part the report was written from is committed beside it
(``latency-workload-parts.json``), so a run of some parts on a fresh checkout keeps the others' sections.
"""

from __future__ import annotations

import argparse
import csv
import json
import multiprocessing
import statistics
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import psycopg
from psycopg.conninfo import conninfo_to_dict, make_conninfo
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from rlqopt.bench.latency_oracle import OracleResult, oracle
from rlqopt.bench.results import RESULTS, save_figure, stamp
from rlqopt.connectors.pg_databases import ensure_database
from rlqopt.connectors.postgres import PostgresConnector
from rlqopt.optimizer.api import default_estimator
from rlqopt.optimizer.context import PlanningContext
from rlqopt.optimizer.cost_models import plan_cost
from rlqopt.optimizer.enumerators import enumerate_plan
from rlqopt.optimizer.latency import LatencyConfig, LatencyQuery, RunCache
from rlqopt.optimizer.learned import LearnedPlanner, TrainConfig
from rlqopt.optimizer.templates import template_id
from rlqopt.optimizer.trained import TrainedModel
from rlqopt.optimizer.training.pipeline import prepare, train_model
from rlqopt.optimizer.training.request import TrainingRequest
from rlqopt.optimizer.training.workload import Workload
from rlqopt.server.active_model import DirectoryModel
from rlqopt.server.commands.learn import BarProgress
from rlqopt.server.proxy import running_in_thread
from rlqopt.server.proxy.build import build_proxy
from rlqopt.server.proxy.guard.policy import Guard
from rlqopt.server.workloads.resolve import job_workload, tpch_workload

console = Console()
PARTS = ("oracle", "cv", "guard", "tpch", "planning")


@dataclass
class Bench:
    """One workload on its database, each query with its planning context on the serving estimator."""

    name: str
    conn: PostgresConnector
    workload: Workload
    queries: dict[str, LatencyQuery]
    columns_of: Any


@dataclass
class Results:
    oracle: dict[str, list[OracleResult]] = field(default_factory=dict)
    cv: dict[str, list[dict[str, Any]]] = field(default_factory=dict)  # per held-out query
    learning: dict[str, list[dict[str, Any]]] = field(default_factory=dict)  # per fold: what learning cost
    guard: dict[str, list[dict[str, Any]]] = field(default_factory=dict)  # per pass and query
    guard_learning: dict[str, dict[str, Any]] = field(default_factory=dict)  # the split-none model's cost
    planning: list[dict[str, Any]] = field(default_factory=list)
    stamps: dict[str, str] = field(default_factory=dict)  # part -> which code, load and command measured it


PARTS_FILE = "latency-workload-parts.json"  # beside the report: every part it was written from, with its stamp


def _part_path(cache_dir: Path, part: str) -> Path:
    return cache_dir / f"part-{part}.json"


def save_part(cache_dir: Path, part: str, data: Any, command: list[str], started: str) -> str:
    """Keep one part's measurements (e.g. "job-cv") with their stamp, so the report can be written from every part
    measured so far; each part is measured in one run, its comparisons side by side."""
    stamped = f"started {started}, saved {stamp()}; `python -m rlqopt.bench.latency_workload {' '.join(command)}`"
    saved = {"stamp": stamped, "saved": time.time(), "data": data}
    _part_path(cache_dir, part).write_text(json.dumps(saved))
    return stamped


def merge_parts(committed: dict[str, dict], measured: dict[str, dict]) -> dict[str, dict]:
    """Per part, the later saved of the committed one (`PARTS_FILE`, what the report was last written from) and the
    one in the cache dir: a run of some parts on a fresh checkout keeps the report's other sections."""
    out = dict(committed)
    for part, saved in measured.items():
        if part not in out or saved.get("saved", 0.0) >= out[part].get("saved", 0.0):
            out[part] = saved
    return out


def read_parts(cache_dir: Path, committed_file: Path) -> dict[str, dict]:
    """Every part measured so far: the committed ones and the cache dir's (`merge_parts`)."""
    committed = json.loads(committed_file.read_text()) if committed_file.is_file() else {}
    measured = {p.stem.removeprefix("part-"): json.loads(p.read_text()) for p in sorted(cache_dir.glob("part-*.json"))}
    return merge_parts(committed, measured)


def results_of(parts: dict[str, dict]) -> Results:
    """The report's sources, by part name ("<workload>-<kind>")."""
    results = Results()
    for part, saved in sorted(parts.items()):
        workload, _, kind = part.rpartition("-")
        data = saved["data"]
        results.stamps[part] = saved["stamp"]
        if kind == "oracle":
            results.oracle[workload] = [OracleResult(**r) for r in data]
        elif kind == "cv":
            results.cv[workload], results.learning[workload] = data["rows"], data["learning"]
        elif kind == "guard":
            results.guard[workload], results.guard_learning[workload] = data["rows"], data["learning"]
        elif kind == "planning":
            results.planning = data
    return results


# ---------------------------------------------------------------- databases


def _loaded(dsn: str, probe: str) -> bool:
    with psycopg.connect(dsn, autocommit=True) as conn:
        return conn.execute("SELECT to_regclass(%s) IS NOT NULL", [probe]).fetchone() == (True,)


def job_bench(server_dsn: str, sf: float, data_dir: Path, prefix: str = "bench") -> Bench:
    from rlqopt.workloads.imdb import synth

    label = f"{sf:g}".replace(".", "_")
    dsn = ensure_database(server_dsn, f"{prefix}_job_sf{label}")
    conn = PostgresConnector(dsn)
    if not _loaded(dsn, "title"):
        console.print(f"loading the synthetic IMDB at sf {sf:g} into {dsn}")
        synth.load_imdb_synth(conn, synth.generate_files(sf, 0, data_dir / f"imdb-synth-sf{label}-seed0"))
    return _bench("job", conn, job_workload())


def generated_bench(server_dsn: str, seed: int, scale: float, prefix: str = "bench") -> Bench:
    from rlqopt.workloads.generated import generate_database

    dsn = ensure_database(server_dsn, f"{prefix}_generated_s{seed}")
    conn = PostgresConnector(dsn)
    generated = generate_database(conn, seed, scale, show_progress=True)
    workload = Workload(
        f"generated-s{seed}", "postgres", {n: q.sql for n, q in generated.queries.items()},
        {n: str(q.template) for n, q in generated.queries.items()},
    )  # fmt: skip
    return _bench("generated", conn, workload)


def tpch_bench(server_dsn: str, sf: float, data_dir: Path, prefix: str = "bench") -> Bench:
    from rlqopt.workloads import tpch

    label = f"{sf:g}".replace(".", "_")
    dsn = ensure_database(server_dsn, f"{prefix}_tpch_sf{label}")
    conn = PostgresConnector(dsn, statement_timeout_s=3600)
    if not _loaded(dsn, "lineitem"):
        console.print(f"loading TPC-H sf {sf:g} into {dsn}")
        tpch.load_tpch(conn, tpch.generate(sf, data_dir / f"tpch-sf{label}"))
    return _bench("tpch", conn, tpch_workload(sf, train_per_template=2, test_per_template=5))


def _bench(name: str, conn: PostgresConnector, workload: Workload) -> Bench:
    estimator = default_estimator(conn)
    request = TrainingRequest(workload=name, split="none")
    prepared = prepare(workload, request, estimator.catalog.columns)
    queries = {
        n: LatencyQuery(n, workload.queries[n], workload.dialect, PlanningContext(prepared.graphs[n], estimator))
        for n in prepared.train
    }
    if prepared.skipped:
        console.print(f"[yellow]{name}: {len(prepared.skipped)} queries have nothing to reorder, left out[/yellow]")
    return Bench(name, conn, workload, queries, estimator.catalog.columns)


# ---------------------------------------------------------------- parts


def _bars() -> Progress:
    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                    console=console)  # fmt: skip


def run_oracle(b: Bench, args: argparse.Namespace) -> list[OracleResult]:
    """The oracle of every query, each kept in ``--cache-dir`` as it is found (a rerun measures only the rest)."""
    path = args.cache_dir / f"oracle-{b.name}-{args.random_orders}orders-{args.repeats}repeats.json"
    done = {r["query"]: OracleResult(**r) for r in (json.loads(path.read_text()) if path.is_file() else [])}
    if args.oracle_measured_only:  # a stopped run's queries, the rest left unmeasured (the report says how many)
        return [done[n] for n in b.queries if n in done]
    with _bars() as bars:
        task = bars.add_task(f"{b.name}: oracle", total=len(b.queries))
        for q in b.queries.values():
            if q.name not in done:
                done[q.name] = oracle(b.conn, q, b.columns_of, random_orders=args.random_orders,
                                      repeats=args.repeats, timeout_s=args.timeout)  # fmt: skip
                path.write_text(json.dumps([asdict(r) for r in done.values()]))
            bars.advance(task)
    return [done[n] for n in b.queries]


def _request(b: Bench, args: argparse.Namespace, split: str, fold: int = 0) -> TrainingRequest:
    return TrainingRequest(
        workload=b.name, objective="latency", split=split, fold=fold,
        train=TrainConfig(updates=args.updates, seed=args.seed),
        latency=LatencyConfig(
            repeats=1, heldout_repeats=args.repeats, plans_per_query=2, timeout_s=args.timeout,
            updates=args.latency_updates, compare_orders=False, seed=args.seed, time_budget_s=args.time_budget,
        ),
    )  # fmt: skip


def _train(b: Bench, request: TrainingRequest, cache: RunCache, cache_path: Path) -> tuple[TrainedModel, float]:
    started = time.perf_counter()
    with _bars() as bars:
        trained = train_model(b.conn, b.workload, request, BarProgress(bars), cache=cache)
    cache.save(cache_path)
    return trained, time.perf_counter() - started


def run_cv(b: Bench, args: argparse.Namespace, cache: RunCache, cache_path: Path) -> tuple[list[dict], list[dict]]:
    rows, learning = [], []
    folds = len(b.workload.predefined.get("cv", ())) or 4
    for fold in range(folds):
        trained, wall = _train(b, _request(b, args, "cv", fold), cache, cache_path)
        trained.save(args.cache_dir / f"model-{b.name}-fold{fold}")
        m = trained.metrics
        learning.append({"fold": fold, "train_queries": m["train_queries"], "executions": m.get("learning_executions"),
                         "learning_wall_s": m["learning_wall_s"], "total_wall_s": wall,
                         "arm_fit_rmse": m.get("arm_fit_rmse"), "arm_bound": m.get("arm_bound")})  # fmt: skip
        rows += [{"fold": fold, **asdict(r)} for r in trained.heldout]
        console.print(f"{b.name} fold {fold}: served/native {m.get('heldout_served_vs_native', float('nan')):.3f}")
    return rows, learning


@dataclass(frozen=True)
class Timed:
    """One client-side execution: its wall time, or the client's limit when the server cancelled it there."""

    seconds: float
    timed_out: bool


def _timed(conn: psycopg.Connection[Any], sql: str, limit_s: float) -> Timed:
    """Run `sql` to its last row; a statement cancelled at the client's `statement_timeout` counts as `limit_s`
    (a lower bound on its time) and the replay goes on, so one slow execution does not stop a whole replay."""
    start = time.perf_counter()
    try:
        conn.execute(sql).fetchall()
    except psycopg.errors.QueryCanceled:
        return Timed(limit_s, True)
    return Timed(time.perf_counter() - start, False)


def _simple(dsn: str, timeout_s: float) -> psycopg.Connection[Any]:
    """A client on the simple protocol (client-side binding): the guard may try an arm there and re-run it natively."""
    options = f"-c statement_timeout={int(timeout_s * 1000)}"
    return psycopg.connect(dsn, autocommit=True, options=options, cursor_factory=psycopg.ClientCursor)


def proxied_first(pass_index: int, query_index: int, sample: int) -> bool:
    """Whether the proxied execution of this sample runs before the direct one. The order alternates by query,
    pass and sample, so neither side always runs second and finds the first one's pages in the buffer cache."""
    return (pass_index + query_index + sample) % 2 == 1


def side_order(pass_index: int, query_index: int, sample: int, *, control: bool) -> list[str]:
    """The order the sides of one sample run in: proxied and native as `proxied_first` says, and the control (a
    second direct connection) at each of the three places in turn, by query and sample."""
    order = ["proxied", "native"] if proxied_first(pass_index, query_index, sample) else ["native", "proxied"]
    if control:
        order.insert((query_index + sample) % 3, "control")
    return order


@dataclass(frozen=True)
class ReplayJob:
    """What a replay needs, plain enough to hand to a fresh process."""

    name: str
    dsn: str
    queries: dict[str, str]
    model_dir: Path
    names: tuple[str, ...]
    passes: int
    timeout_s: float
    last_samples: int


def replay(
    b: Bench, model_dir: Path, names: Sequence[str], passes: int, timeout_s: float, last_samples: int
) -> list[dict[str, Any]]:
    """`replay_in_process` in a fresh process (spawned): the proxy and the clients run as a user's would, in a
    process of their own, not beside the training's heap, threads and caches."""
    job = ReplayJob(b.name, b.conn.dsn, dict(b.workload.queries), model_dir, tuple(names), passes, timeout_s,
                    last_samples)  # fmt: skip
    with ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn")) as pool:
        return pool.submit(replay_in_process, job).result()


def replay_in_process(job: ReplayJob) -> list[dict[str, Any]]:
    """`passes` rounds of each query directly (native) and through the guarded proxy, interleaved per query
    (client-side time; which side runs first alternates, `proxied_first`).

    The last pass runs each query `last_samples` times each way, interleaved, and keeps the medians; it also runs
    each query on a second direct connection (the control, in turn at each of the three places), so the report
    can say how often native measured against native itself is off by more than a target allows (the noise
    floor). Every proxied execution records what the guard ran and why (`Guard.last_choice`): the arm, whether it
    explored, whether it ran out of time. An execution the client's `timeout_s` cancels counts at `timeout_s`,
    flagged per side.
    """
    passes, timeout_s, last_samples = job.passes, job.timeout_s, job.last_samples
    server = build_proxy(backend="postgres", upstream_dsn=job.dsn, listen_host="127.0.0.1", listen_port=0,
                         choose=DirectoryModel(job.model_dir).choice, guard=True, planning_budget_s=30.0)  # fmt: skip
    info = conninfo_to_dict(job.dsn)
    database = str(info.get("dbname"))
    guard = server.guard
    assert guard is not None
    out = []
    with running_in_thread(server):
        via = make_conninfo(**{**info, "host": "127.0.0.1", "port": server.port})  # type: ignore[arg-type]
        with (
            _simple(job.dsn, timeout_s) as direct,
            _simple(job.dsn, timeout_s) as control_conn,
            _simple(via, timeout_s) as proxied,
            _bars() as bars,
        ):
            total = (passes - 1 + last_samples) * len(job.names)
            task = bars.add_task(f"{job.name}: replay through the guard", total=total)
            for k in range(passes):
                last = k == passes - 1
                for j, name in enumerate(job.names):
                    sql = job.queries[name]
                    template = template_id(sql)
                    native: list[Timed] = []
                    served: list[Timed] = []
                    control: list[Timed] = []
                    ran: list[dict[str, Any]] = []
                    for i in range(last_samples if last else 1):
                        for side in side_order(k, j, i, control=last):
                            if side == "proxied":
                                served.append(_guarded(guard, proxied, sql, database, template, ran, timeout_s))
                            elif side == "native":
                                native.append(_timed(direct, sql, timeout_s))
                            else:
                                control.append(_timed(control_conn, sql, timeout_s))
                        bars.advance(task)
                    row = {"pass": k, "query": name,
                           "native_s": statistics.median(t.seconds for t in native),
                           "proxied_s": statistics.median(t.seconds for t in served),
                           "native_samples": [t.seconds for t in native],
                           "proxied_samples": [t.seconds for t in served],
                           "native_timeouts": sum(t.timed_out for t in native),
                           "proxied_timeouts": sum(t.timed_out for t in served), "ran": ran}  # fmt: skip
                    if control:
                        row["control_s"] = statistics.median(t.seconds for t in control)
                        row["control_samples"] = [t.seconds for t in control]
                    out.append(row)
        snapshot = server.metrics.snapshot()
    console.print(f"{job.name}: guard explorations {snapshot['guard_explorations']}, "
                  f"timeouts {snapshot['guard_timeouts']}")  # fmt: skip
    return out


def _guarded(
    guard: Guard,
    conn: psycopg.Connection[Any],
    sql: str,
    database: str,
    template: str,
    ran: list[dict[str, Any]],
    limit_s: float,
) -> Timed:
    """One execution through the proxy; what the guard chose for it goes to `ran` (relayed: the guard was not asked,
    the statement had nothing to reorder or its planning fell back)."""
    executions, timeouts = guard.executions, guard.timeouts
    timed = _timed(conn, sql, limit_s)
    choice = guard.last_choice(database, template) if guard.executions > executions else None
    ran.append({"arm": choice.arm if choice else "relayed", "explore": bool(choice and choice.explore),
                "reason": choice.reason if choice else "", "timed_out": guard.timeouts > timeouts})  # fmt: skip
    return timed


def run_guard(b: Bench, args: argparse.Namespace, cache: RunCache, cache_path: Path) -> tuple[list[dict], dict]:
    trained, wall = _train(b, _request(b, args, "none"), cache, cache_path)
    model_dir = args.cache_dir / f"model-{b.name}"
    trained.save(model_dir)
    learning = {"executions": trained.metrics.get("learning_executions"), "learning_wall_s": wall}
    return replay(b, model_dir, list(b.queries), args.passes, args.timeout, args.last_samples), learning


def run_tpch(args: argparse.Namespace, cache_path: Path) -> tuple[list[dict], dict]:
    b = tpch_bench(args.pg_dsn, args.tpch_sf, args.data_dir, args.db_prefix)
    cache = RunCache.load(cache_path)
    request = _request(b, args, "random")
    trained, wall = _train(b, request, cache, cache_path)
    model_dir = args.cache_dir / "model-tpch"
    trained.save(model_dir)
    tested = [n for n in b.queries if n.startswith("test-")]
    learning = {"executions": trained.metrics.get("learning_executions"), "learning_wall_s": wall}
    return replay(b, model_dir, tested, args.tpch_passes, args.timeout, args.last_samples), learning


PLANNERS = ("hybrid", "dpccp", "left_deep")


def planning_row(name: str, fresh: Callable[[], PlanningContext], planner: LearnedPlanner, repeats: int = 5
                 ) -> dict[str, Any]:  # fmt: skip
    """One query's planning seconds per planner (median of `repeats`, each on a fresh context from ``fresh``, the
    planners interleaved), and the cost of the hybrid's and left-deep DP's plans over DPccp's (the optimum) under
    the model's cost model: ``hybrid_cost`` and ``left_deep_cost``."""
    model = planner.model.cost_model
    times: dict[str, list[float]] = {m: [] for m in PLANNERS}
    cost: dict[str, float] = {}
    relations = 0
    for _ in range(repeats):
        ctx = fresh()
        relations = ctx.graph.n
        learned = planner.plan(ctx)
        times["hybrid"].append(learned.planning_s)
        cost["hybrid"] = plan_cost(learned.plan, model, ctx)
        for method in ("dpccp", "left_deep"):
            result = enumerate_plan(method, fresh(), model)
            times[method].append(result.planning_s)
            cost[method] = result.cost
    ratios = {f"{m}_cost": cost[m] / cost["dpccp"] for m in ("hybrid", "left_deep")}
    return {"query": name, "relations": relations, **{m: statistics.median(t) for m, t in times.items()}, **ratios}


def run_planning(b: Bench, model_dir: Path, repeats: int = 5) -> list[dict[str, Any]]:
    """`planning_row` of every query for the model's hybrid planner."""
    from rlqopt.optimizer.model_store import load_planner

    planner: LearnedPlanner = load_planner(model_dir, b.conn)
    return [planning_row(name, partial(PlanningContext, q.ctx.graph, q.ctx.estimator), planner, repeats)
            for name, q in b.queries.items()]  # fmt: skip


def planning_lines(rows: list[dict[str, Any]]) -> list[str]:
    """The planning section: median ms per relation count, and the geomean cost over DPccp's (rows measured before
    the bench kept costs leave those cells empty)."""
    lines = ["## Planning time by relations (median ms)", "",
             "Cost: the plan's cost over DPccp's optimum under the model's cost model, geomean over the queries "
             "(target at 17 relations: DPccp / hybrid >= 100 with a hybrid cost <= 1.05).", "",
             "| relations | queries | hybrid | DPccp | left-deep | DPccp / hybrid | hybrid cost / DPccp | "
             "left-deep cost / DPccp |",
             "|---:|---:|---:|---:|---:|---:|---:|---:|"]  # fmt: skip
    for n in sorted({p["relations"] for p in rows}):
        same = [p for p in rows if p["relations"] == n]
        med = {m: 1000 * statistics.median(p[m] for p in same) for m in PLANNERS}
        geo = {m: f"{statistics.geometric_mean(p[m] for p in same):.3f}" if all(m in p for p in same) else ""
               for m in ("hybrid_cost", "left_deep_cost")}  # fmt: skip
        lines.append(f"| {n} | {len(same)} | {med['hybrid']:.2f} | {med['dpccp']:.2f} | {med['left_deep']:.2f} "
                     f"| {med['dpccp'] / med['hybrid']:.1f} | {geo['hybrid_cost']} | {geo['left_deep_cost']} "
                     "|")  # fmt: skip
    return [*lines, ""]


# ---------------------------------------------------------------- report


def _cv_summary(name: str, cv_rows: list[dict], oracle_rows: list[OracleResult]) -> dict[str, Any]:
    best = {o.query: o for o in oracle_rows}
    rows = [r for r in cv_rows if r["query"] in best]
    native = sum(r["native_s"] for r in rows)
    served = sum(r["served_s"] for r in rows)
    oracle_total = sum(best[r["query"]].best_s * r["native_s"] / best[r["query"]].native_s for r in rows)
    room = [r for r in rows if best[r["query"]].best_s <= 0.6 * best[r["query"]].native_s]
    ratios = [r["served_s"] / r["native_s"] for r in rows]
    return {
        "workload": name, "queries": len(rows), "native_s": native, "served_s": served, "oracle_s": oracle_total,
        "capture": (native - served) / (native - oracle_total) if native > oracle_total else float("nan"),
        "oracle_room": len(room), "reached_0_6": sum(r["served_s"] <= 0.6 * r["native_s"] for r in room),
        "worst": max(ratios, default=float("nan")), "over_1_2": sum(x > 1.2 for x in ratios),
        "variants": sum(r["arm"] != "native" for r in rows),
    }  # fmt: skip


def learning_lines(results: Results) -> list[str]:
    """What each training cost, and how far its arm model trusts itself (fit rmse, out-of-bag bound)."""
    lines = ["## What learning cost", "", "| workload | fold | training queries | executions | wall s | "
             "arm model: fit rmse | out-of-bag bound |", "|---|---|---:|---:|---:|---:|---:|"]  # fmt: skip
    for name, folds in results.learning.items():
        for f in folds:
            bound = _log_figure(f.get("arm_bound"), "inf" if f.get("arm_fit_rmse") is not None else "")
            lines.append(f"| {name} | {f['fold']} | {f['train_queries']} | {f['executions']} | "
                         f"{f['learning_wall_s']:.0f} | {_log_figure(f.get('arm_fit_rmse'))} | {bound} |")  # fmt: skip
    for name, extra in results.guard_learning.items():
        lines.append(f"| {name} (the guard's model) | none | | {extra['executions']} | "
                     f"{extra['learning_wall_s']:.0f} | | |")  # fmt: skip
    lines += ["", "Executions repeated across folds were measured once (a shared `RunCache`), so later folds "
              "cost less than the first. The arm model's out-of-bag bound: how much slower than predicted (log) "
              f"its arms ran on queries a member never saw, the {1 - LatencyConfig().arm_risk:.0%} quantile; a "
              "variant is chosen only if still faster with it (inf: too few queries to say, native stays).",
              ""]  # fmt: skip
    return lines


def _log_figure(value: float | None, absent: str = "") -> str:
    """A log-latency figure of the arm model (None: not measured, or for the bound, infinite)."""
    return absent if value is None else f"{value:.2f}"


def _ran_label(run: dict[str, Any]) -> str:
    """One proxied execution as the report writes it: the arm, `*` when it explored, `!` when it ran out of time."""
    return run["arm"] + ("*" if run["explore"] else "") + ("!" if run["timed_out"] else "")


def _pass_breakdown(rows: list[dict]) -> dict[str, int]:
    """What the guard ran in one pass's proxied executions (rows measured before the instrumentation count none),
    and how many executions the client's limit cancelled on each side."""
    ran = [r for row in rows for r in row.get("ran", [])]
    return {
        "executions": len(ran), "native": sum(r["arm"] == "native" for r in ran),
        "variant": sum(r["arm"] not in ("native", "relayed") and not r["explore"] for r in ran),
        "explored": sum(r["explore"] for r in ran), "timed_out": sum(r["timed_out"] for r in ran),
        "relayed": sum(r["arm"] == "relayed" for r in ran),
        "native_client_timeouts": sum(row.get("native_timeouts", 0) for row in rows),
        "proxied_client_timeouts": sum(row.get("proxied_timeouts", 0) for row in rows),
    }  # fmt: skip


VARIANT, NATIVE_ONLY, UNRECORDED = "served a variant", "served native", "not recorded"


def served_group(row: dict[str, Any]) -> str:
    """Which comparison a last-pass template belongs to: `VARIANT` when any of its proxied executions ran another
    arm than the native plan (served, explored or timed out: what the guard's choices cost or saved), `NATIVE_ONLY`
    when all ran the native plan or were relayed untouched (its ratio is the proxy's hop plus noise, not a choice
    of the guard's), `UNRECORDED` for replays from before the bench kept what ran."""
    if "ran" not in row:
        return UNRECORDED
    return VARIANT if any(r["arm"] not in ("native", "relayed") for r in row["ran"]) else NATIVE_ONLY


def _samples(row: dict[str, Any]) -> int:
    return len(row["native_samples"]) if "native_samples" in row else int(row.get("samples", 1))


def _group_summary(rows: list[dict], ratios: dict[str, float]) -> dict[str, Any]:
    return {
        "templates": len(rows), "native_s": sum(r["native_s"] for r in rows),
        "proxied_s": sum(r["proxied_s"] for r in rows),
        "geomean": statistics.geometric_mean([ratios[r["query"]] for r in rows]) if rows else float("nan"),
        "worst": max((ratios[r["query"]] for r in rows), default=float("nan")),
        "over_1_1": sum(ratios[r["query"]] > 1.1 for r in rows),
    }  # fmt: skip


def replay_summary(name: str, rows: list[dict]) -> dict[str, Any]:
    """Bao's cumulative curve and the last pass per template (median of its samples, proxied / native), the last
    pass split by `served_group`: the targets are on the whole workload, the split says what the guard caused."""
    passes = sorted({r["pass"] for r in rows})
    cum_native = cum_proxy = 0.0
    by_pass = []
    for k in passes:
        cum_native += sum(r["native_s"] for r in rows if r["pass"] == k)
        cum_proxy += sum(r["proxied_s"] for r in rows if r["pass"] == k)
        by_pass.append((k, cum_native, cum_proxy))
    last = [r for r in rows if r["pass"] == passes[-1]]
    ratios = {r["query"]: r["proxied_s"] / max(r["native_s"], 1e-9) for r in last}
    slower = sorted((r for r in last if ratios[r["query"]] > 1.1), key=lambda r: -ratios[r["query"]])
    # The noise floor: native against native itself (a second direct connection), where the replay measured it.
    floor = [r["control_s"] / max(r["native_s"], 1e-9) for r in last if "control_s" in r]
    groups = {g: _group_summary([r for r in last if served_group(r) == g], ratios)
              for g in (VARIANT, NATIVE_ONLY, UNRECORDED)}  # fmt: skip
    return {
        "workload": name, "by_pass": by_pass, "last_native_s": sum(r["native_s"] for r in last),
        "last_proxied_s": sum(r["proxied_s"] for r in last), "worst_last": max(ratios.values()),
        "over_1_1_last": len(slower), "samples_last": min(_samples(r) for r in last),
        "control_over_1_1_last": sum(x > 1.1 for x in floor) if floor else None,
        "control_worst_last": max(floor, default=None),
        "at_or_below_by_pass_2": len(by_pass) > 1 and by_pass[1][2] <= by_pass[1][1],
        "groups": {g: s for g, s in groups.items() if s["templates"]},
        "breakdown": [_pass_breakdown([r for r in rows if r["pass"] == k]) for k in passes],
        "slower": [(r["query"], ratios[r["query"]], r["native_s"], served_group(r),
                    " ".join(_ran_label(x) for x in r.get("ran", []))) for r in slower],
    }  # fmt: skip


def _met(ok: bool) -> str:
    return "met" if ok else "missed"


def _guard_lines(replays: list[dict[str, Any]]) -> list[str]:
    """The guard section: the targets on the whole workload, then the last pass split by what the proxy ran."""
    if not replays:
        return []
    lines = ["## The guard: the workload replayed through the proxy", "",
             "Targets: cumulative time at or below native's by the second pass; no template slower than "
             "1.1 x native in the last pass (TPC-H: total <= native, worst <= 1.1 x). Native runs directly on "
             "PostgreSQL, so the proxy's hop counts against the guard; each query runs both ways in turn, which "
             "side first alternating; the last pass keeps the median of its samples per template. An execution "
             "the client's limit (`--timeout`) cancelled counts at that limit. *Noise floor*: in the last pass each "
             "query also ran on a second direct connection (in turn at each place), and the column counts the "
             "templates whose median there is > 1.1 x native's: what a proxy that costs nothing would show.", "",
             "| workload | cumulative native / proxied by pass | by pass 2 | last pass native s | last pass "
             "proxied s | worst in last pass | > 1.1x in last pass | noise floor: direct vs direct > 1.1x (worst) "
             "| samples per template in last pass |",
             "|---|---|---|---:|---:|---:|---:|---:|---:|"]  # fmt: skip
    for r in replays:
        cum = ", ".join(f"{k + 1}: {a:.1f} / {b:.1f}" for k, a, b in r["by_pass"])
        floor = ("not measured" if r.get("control_over_1_1_last") is None
                 else f"{r['control_over_1_1_last']} ({r['control_worst_last']:.2f})")  # fmt: skip
        lines.append(f"| {r['workload']} | {cum} | {_met(r['at_or_below_by_pass_2'])} | {r['last_native_s']:.1f} | "
                     f"{r['last_proxied_s']:.1f} | {r['worst_last']:.2f} | {r['over_1_1_last']} "
                     f"({_met(r['over_1_1_last'] == 0)}) | {floor} | {r['samples_last']} |")  # fmt: skip
    lines += ["", "The last pass by what the proxy ran for the template: *served a variant* (any of its proxied "
              "executions ran another arm than the native plan: served, explored or timed out), *served native* "
              "(every execution ran the native plan or was relayed untouched: the ratio is the proxy's hop plus "
              "measurement noise, no choice of the guard's).", "",
              "| workload | templates | group | native s | proxied s | geomean proxied / native | worst | > 1.1x |",
              "|---|---:|---|---:|---:|---:|---:|---:|"]  # fmt: skip
    for r in replays:
        for group, g in r["groups"].items():
            lines.append(f"| {r['workload']} | {g['templates']} | {group} | {g['native_s']:.1f} | {g['proxied_s']:.1f} "
                         f"| {g['geomean']:.3f} | {g['worst']:.2f} | {g['over_1_1']} |")  # fmt: skip
    lines += ["", "What the guard ran through the proxy, per pass: the native plan, a variant it served as "
              "measured faster, an exploration (5% budget), a variant that ran out of the guard's time (then ran "
              "natively), or the statement relayed without asking it (nothing to reorder, or planning fell back); "
              "and the executions the client's limit cancelled, directly and through the proxy.", "",
              "| workload | pass | proxied executions | native | variant | explored | timed out | relayed | "
              "client timeouts direct | client timeouts proxied |",
              "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]  # fmt: skip
    for r in replays:
        for k, n in enumerate(r["breakdown"] if any(b["executions"] for b in r["breakdown"]) else []):
            lines.append(f"| {r['workload']} | {k + 1} | {n['executions']} | {n['native']} | {n['variant']} | "
                         f"{n['explored']} | {n['timed_out']} | {n['relayed']} | {n['native_client_timeouts']} | "
                         f"{n['proxied_client_timeouts']} |")  # fmt: skip
    for r in replays:
        if r["slower"]:
            worst = "; ".join(f"{q} {x:.2f}x of {1000 * n:.1f} ms, {g}" + (f" ({ran})" if ran else "")
                              for q, x, n, g, ran in r["slower"])  # fmt: skip
            lines += ["", f"{r['workload']}, last pass, templates > 1.1 x native (median ratio, native's median, "
                      f"group, what the proxy ran: `*` explored, `!` timed out): {worst}."]  # fmt: skip
    return [*lines, ""]


def write_report(results: Results, args: argparse.Namespace, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    with (out / "latency-workload.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["workload", "part", "query", "fold_or_pass", "native_s", "value_s", "arm_or_best"])
        for name, found in results.oracle.items():
            w.writerows([name, "oracle", o.query, "", o.native_s, o.best_s, o.best] for o in found)
        for name, held in results.cv.items():
            w.writerows([name, "cv", r["query"], r["fold"], r["native_s"], r["served_s"], r["arm"]] for r in held)
        for name, replayed in results.guard.items():
            w.writerows([name, "guard", r["query"], r["pass"], r["native_s"], r["proxied_s"],
                         " ".join(_ran_label(x) for x in r.get("ran", []))] for r in replayed)  # fmt: skip
    lines = [
        f"# The learned optimizer by measured latency (written {stamp()})",
        "",
        f"PostgreSQL {_pg_version(args.pg_dsn)}, 2 cores. Each part below was measured in one run, its "
        "comparisons side by side (medians of interleaved runs); the parts were measured as listed:",
        "",
    ]
    lines += [f"- {part}: {how}" for part, how in sorted(results.stamps.items())] + [""]  # fmt: skip
    cv_summaries = [_cv_summary(n, results.cv[n], results.oracle[n]) for n in results.cv if n in results.oracle]
    if results.oracle:
        lines += [
            "## The oracle: how much there is to find",
            "",
            "| workload | queries | native s | oracle s | "
            "oracle / native | queries the oracle takes to <= 0.6 x native |",
            "|---|---:|---:|---:|---:|---:|",
        ]
        for name, found in results.oracle.items():
            n, o = sum(r.native_s for r in found), sum(r.best_s for r in found)
            room = sum(r.best_s <= 0.6 * r.native_s for r in found)
            lines.append(f"| {name} | {len(found)} | {n:.1f} | {o:.1f} | {o / n:.3f} | {room} |")
        lines.append("")
    if cv_summaries:
        lines += ["## Held-out folds (4-fold CV): the model's choice against native and the oracle", "",
                  "Targets: capture >= 70% of the oracle's saving; <= 0.6 x native wherever the oracle reaches it; "
                  "no query > 1.2 x native.", "",
                  "| workload | queries | native s | served s | oracle s | saving captured | oracle <= 0.6x | "
                  "reached <= 0.6x | worst | > 1.2x | served a variant |",
                  "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]  # fmt: skip
        for s in cv_summaries:
            lines.append(
                f"| {s['workload']} | {s['queries']} | {s['native_s']:.1f} | {s['served_s']:.1f} | {s['oracle_s']:.1f} "
                f"| {100 * s['capture']:.0f}% | {s['oracle_room']} | {s['reached_0_6']} | {s['worst']:.2f} "
                f"| {s['over_1_2']} | {s['variants']} |"
            )
        for s in cv_summaries:
            if s["queries"] < len(results.cv[s["workload"]]):
                lines.append(f"\n{s['workload']}: the oracle was measured on {s['queries']} of "
                             f"{len(results.cv[s['workload']])} held-out queries (its run was stopped); this row "
                             "covers those queries only. Over every held-out query: native "
                             f"{sum(r['native_s'] for r in results.cv[s['workload']]):.1f} s, served "
                             f"{sum(r['served_s'] for r in results.cv[s['workload']]):.1f} s.")  # fmt: skip
        lines.append("")
    if results.learning or results.guard_learning:
        lines += learning_lines(results)
    replays = [replay_summary(n, rows) for n, rows in results.guard.items()]
    lines += _guard_lines(replays)
    if results.planning:
        lines += planning_lines(results.planning)
    (out / "latency-workload.md").write_text("\n".join(lines) + "\n")
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    for s in cv_summaries:
        axes[0].bar([f"{s['workload']}\nnative", f"{s['workload']}\nlearned", f"{s['workload']}\noracle"],
                    [s["native_s"], s["served_s"], s["oracle_s"]], color=["grey", "tab:blue", "tab:green"])  # fmt: skip
    axes[0].set_ylabel("held-out total latency, s")
    axes[0].set_title("Held-out folds: native, learned, oracle")
    for r in replays:
        ks = [k + 1 for k, _, _ in r["by_pass"]]
        axes[1].plot(ks, [a for _, a, _ in r["by_pass"]], "--", label=f"{r['workload']} native")
        axes[1].plot(ks, [b for _, _, b in r["by_pass"]], "-o", label=f"{r['workload']} through the guard")
    axes[1].set_xlabel("pass")
    axes[1].set_ylabel("cumulative latency, s")
    axes[1].set_title("Replay through the guard (Bao's plot)")
    if replays:
        axes[1].legend(fontsize=8)
    save_figure(fig, out / "latency-workload.png")


def _pg_version(dsn: str) -> str:
    with psycopg.connect(dsn) as conn:
        row = conn.execute("SHOW server_version").fetchone()
    return str(row[0]) if row else "?"


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--pg-dsn", default="postgresql://postgres@127.0.0.1:5432/postgres", help="server to use")
    parser.add_argument("--parts", default=",".join(PARTS), help="'' writes the report from the parts measured so far")
    parser.add_argument("--workloads", default="job,generated")
    parser.add_argument("--job-sf", type=float, default=0.1)
    parser.add_argument("--gen-seed", type=int, default=2)
    parser.add_argument("--gen-scale", type=float, default=1.0)
    parser.add_argument("--tpch-sf", type=float, default=1.0)
    parser.add_argument("--random-orders", type=int, default=10)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--oracle-measured-only", action="store_true",
                        help="the oracle part from the queries a stopped run measured, measuring no more")  # fmt: skip
    parser.add_argument("--passes", type=int, default=5)
    parser.add_argument("--tpch-passes", type=int, default=3)
    parser.add_argument("--last-samples", type=int, default=3,
                        help="runs of each query each way in the replay's last pass (medians)")  # fmt: skip
    parser.add_argument("--db-prefix", default="bench", help="the bench's databases are PREFIX_job_sf0_1, ...")
    parser.add_argument("--timeout", type=float, default=60.0, help="per execution, seconds")
    parser.add_argument(
        "--time-budget",
        type=float,
        default=None,
        help="seconds of the executing phases per training, each an equal share of what is left",
    )
    parser.add_argument("--updates", type=int, default=2000)
    parser.add_argument("--latency-updates", type=int, default=500)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--cache-dir", type=Path, default=Path("data/bench-latency"))
    parser.add_argument("--data-dir", type=Path, default=Path("data"))
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    args.argv = list(argv) if argv is not None else __import__("sys").argv[1:]
    parts = set(args.parts.split(",")) if args.parts else set()
    started = stamp()  # the code that measures is the code at the start: a commit made meanwhile is not in it
    args.cache_dir.mkdir(parents=True, exist_ok=True)
    for name in args.workloads.split(",") if parts - {"tpch"} else []:
        b = job_bench(args.pg_dsn, args.job_sf, args.data_dir, args.db_prefix) if name == "job" else generated_bench(
            args.pg_dsn, args.gen_seed, args.gen_scale, args.db_prefix
        )  # fmt: skip
        cache_path = args.cache_dir / f"runs-{b.name}.json"
        cache = RunCache.load(cache_path)
        if "cv" in parts:
            rows, learning = run_cv(b, args, cache, cache_path)
            save_part(args.cache_dir, f"{name}-cv", {"rows": rows, "learning": learning}, args.argv, started)
        if "oracle" in parts:
            save_part(args.cache_dir, f"{name}-oracle", [asdict(r) for r in run_oracle(b, args)], args.argv, started)
        if "guard" in parts:
            rows, guard_learning = run_guard(b, args, cache, cache_path)
            save_part(args.cache_dir, f"{name}-guard", {"rows": rows, "learning": guard_learning}, args.argv, started)
        if "planning" in parts and name == "job":
            planned = run_planning(b, args.cache_dir / f"model-{b.name}")
            save_part(args.cache_dir, "job-planning", planned, args.argv, started)
    if "tpch" in parts:
        rows, tpch_learning = run_tpch(args, args.cache_dir / "runs-tpch.json")
        save_part(args.cache_dir, "tpch-guard", {"rows": rows, "learning": tpch_learning}, args.argv, started)
    parts_measured = read_parts(args.cache_dir, args.out / PARTS_FILE)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / PARTS_FILE).write_text(json.dumps(parts_measured, indent=0))
    write_report(results_of(parts_measured), args, args.out)
    table = Table("file")
    for f in ("latency-workload.md", "latency-workload.csv", "latency-workload.png", PARTS_FILE):
        table.add_row(str(args.out / f))
    console.print(table)


if __name__ == "__main__":
    main()
