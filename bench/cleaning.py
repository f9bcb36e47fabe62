"""AlphaClean benchmarks, side by side in one run:

(a) fusion     the fused compiled program against one UPDATE per transformation, on a 1M-row synthetic
               table in DuckDB and PostgreSQL, for growing prefixes of a program found by search;
(b) learned    per-block search time for the i-th block with and without learned pruning (same blocks);
(c) strategies best-first against BFS and DFS on one block as the block grows;
(d) sigma      search time against the size of the transformation language |Sigma|, with and without learning.

    .venv/bin/python -m rlqopt.bench.cleaning          # all four
    .venv/bin/python -m rlqopt.bench.cleaning --part a --rows 200000

Every timing is wall time of exactly the named work: (a) the statements only (a fresh copy of the table is
made before each timed run and not timed); (b)-(d) `cleaning.search` / `search_block` calls. Writes
docs/results/cleaning-{fusion,learned,strategies,sigma}.{md,csv,png}.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import os
import statistics
import time
import uuid
from collections.abc import Callable, Sequence
from typing import Any

import matplotlib
import pandas as pd
from rich.console import Console
from rich.progress import Progress
from rich.table import Table

from rlqopt.bench.engines import available_engines
from rlqopt.bench.results import RESULTS, save_figure, stamp
from rlqopt.cleaning import Program, compile_sql, compile_unfused, optimise, parse_spec, search
from rlqopt.cleaning.search import SearchResult, Strategy, search_block
from rlqopt.cleaning.spec import BoundSpec
from rlqopt.cleaning.synthetic import DirtyTable, dirty_table
from rlqopt.connectors import Connector, quote_ident

matplotlib.use("Agg")
import matplotlib.pyplot as plt

console = Console()


def bind(table: DirtyTable, *, find_replace: bool = True, **search_options: Any) -> BoundSpec:
    """FD constraints for `table`, their conditional-assign repairs, and (optionally) a find-replace template
    per attribute: a larger language with many useless candidates, as a user listing generic fixes gets."""
    spec: dict[str, Any] = {"constraints": [{"fd": f} for f in table.fds()], "search": search_options}
    if find_replace:
        spec["templates"] = [{"find_replace": {"attr": a}} for a in table.attributes]
        spec["derive_templates"] = True
    return parse_spec(spec).bind(table.dirty)


def write(name: str, rows: Sequence[dict[str, Any]], md: list[str]) -> None:
    RESULTS.mkdir(parents=True, exist_ok=True)
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    md = [*md, "", f"Machine: {os.cpu_count()} cores, shared; load average (1/5/15 min) when written: {load}."]
    with (RESULTS / f"cleaning-{name}.csv").open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    (RESULTS / f"cleaning-{name}.md").write_text("\n".join(md) + "\n")
    console.print(f"wrote {RESULTS / f'cleaning-{name}.md'}")


def show(title: str, rows: Sequence[dict[str, Any]]) -> None:
    table = Table(*rows[0].keys(), title=title)
    for row in rows:
        table.add_row(*(_cell(v) for v in row.values()))
    console.print(table)


def _cell(value: Any) -> str:
    return f"{value:.4g}" if isinstance(value, float) else str(value)


def md_table(rows: Sequence[dict[str, Any]]) -> list[str]:
    keys = list(rows[0])
    out = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    out += ["| " + " | ".join(_cell(r[k]) for k in keys) + " |" for r in rows]
    return out


# -- (a) fusion ----------------------------------------------------------------------------------------


def _run_once(conn: Connector, base: str, statements: list[str], table: str) -> float:
    """Wall time of `statements` on a fresh copy of `base` (the copy is not timed)."""
    conn.execute(f"CREATE TABLE {quote_ident(table)} AS SELECT * FROM {quote_ident(base)}")
    try:
        start = time.perf_counter()
        for statement in statements:
            conn.execute(statement)
        return time.perf_counter() - start
    finally:
        conn.execute(f"DROP TABLE {quote_ident(table)}")


def _timed_pair(conn: Connector, base: str, fused: list[str], unfused: list[str], reps: int) -> tuple[float, float]:
    """Median times of both variants over `reps` rounds, alternating which goes first so neither always gets
    the colder cache, after one untimed warm-up run of each."""
    _run_once(conn, base, fused, "fusion_run")
    _run_once(conn, base, unfused, "fusion_run")
    times: dict[str, list[float]] = {"fused": [], "unfused": []}
    for rep in range(reps):
        order = [("fused", fused), ("unfused", unfused)]
        for name, statements in order if rep % 2 == 0 else order[::-1]:
            times[name].append(_run_once(conn, base, statements, "fusion_run"))
    return statistics.median(times["fused"]), statistics.median(times["unfused"])


def bench_fusion(rows: int, sample_entities: int, reps: int, seed: int) -> None:
    entities = max(rows // 100, sample_entities)
    big = dirty_table(entities, rows // entities, attributes=6, error_rate=0.03, seed=seed)
    sample = DirtyTable(
        big.dirty[big.dirty["k"].isin(big.dirty["k"].unique()[:sample_entities])],
        big.clean[big.clean["k"].isin(big.clean["k"].unique()[:sample_entities])],
        big.key,
        big.attributes,
    )
    bound = bind(sample, find_replace=False, learned_pruning=True)
    console.print(f"(a) searching a {len(sample.dirty)}-row sample for the program ...")
    found = search(sample.dirty, bound.quality, bound.templates, bound.config)
    program = optimise(found.program, sample.dirty)
    console.print(f"(a) program: {len(program)} steps; table: {len(big.dirty)} rows")
    conns = available_engines(console, "fusion measured")
    lengths = sorted({n for n in (1, 10, 50, len(program)) if n <= len(program)})
    results: list[dict[str, Any]] = []
    base = f"fusion_base_{uuid.uuid4().hex[:6]}"
    for conn in conns:
        conn.load_df(base, big.dirty)
        try:
            for n in lengths:
                prefix = Program(program.steps[:n])
                fused = compile_sql(prefix, conn.dialect, table="fusion_run")
                unfused = compile_unfused(prefix, conn.dialect, table="fusion_run")
                t_fused, t_unfused = _timed_pair(conn, base, fused, unfused, reps)
                results.append(
                    {
                        "engine": conn.dialect,
                        "rows": len(big.dirty),
                        "steps": n,
                        "fused_statements": len(fused),
                        "fused_s": t_fused,
                        "unfused_statements": len(unfused),
                        "unfused_s": t_unfused,
                        "speedup": t_unfused / t_fused,
                    }
                )
                show("(a) fusion", results[-1:])
        finally:
            conn.execute(f"DROP TABLE {quote_ident(base)}")
            conn.close()
    fig, ax = plt.subplots(figsize=(6, 4))
    for engine in dict.fromkeys(r["engine"] for r in results):
        rs = [r for r in results if r["engine"] == engine]
        ax.plot([r["steps"] for r in rs], [r["fused_s"] for r in rs], "o-", label=f"{engine} fused")
        ax.plot([r["steps"] for r in rs], [r["unfused_s"] for r in rs], "s--", label=f"{engine} one UPDATE per step")
    ax.set(xscale="log", yscale="log", xlabel="program steps", ylabel="seconds", title=f"{len(big.dirty):,} rows")
    ax.legend()
    save_figure(fig, RESULTS / "cleaning-fusion.png")
    md = [
        "# (a) Fused compiled program vs one UPDATE per transformation",
        "",
        f"Measured: {stamp()}.",
        "",
        f"Generated by `.venv/bin/python -m rlqopt.bench.cleaning --part a` on a {len(big.dirty):,}-row synthetic "
        "table",
        f"(`cleaning.synthetic.dirty_table`: {entities} entities x {rows // entities} rows, 6 FD-determined text",
        "attributes, 3% typos, no indexes). The program is what best-first search found on the rows of the first",
        f"{sample_entities} entities ({len(program)} conditional assignments, `k = ... -> a_i := ...`); prefixes of it",
        "are timed. Fused = `compile_sql` (dependent steps would get extra stages; these have none); unfused =",
        "`compile_unfused`, one UPDATE per step. Each run starts from a fresh copy of the table (copy not timed);",
        f"after one untimed warm-up of each, times are the median of {reps} runs alternating which variant goes",
        "first, in autocommit mode (one transaction per statement).",
        "",
        *md_table(results),
        "",
        "![fusion](cleaning-fusion.png)",
    ]
    write("fusion", results, md)


# -- (b) learned pruning per block ----------------------------------------------------------------------


def _searches_both_ways(table: DirtyTable, reps: int) -> dict[bool, list[SearchResult]]:
    """`reps` searches of one round without and with learned pruning, interleaved, by `learned`."""
    bounds = {learned: bind(table, learned_pruning=learned, rounds=1) for learned in (False, True)}
    results: dict[bool, list[SearchResult]] = {False: [], True: []}
    for _ in range(reps):
        for learned, bound in bounds.items():
            results[learned].append(search(table.dirty, bound.quality, bound.templates, bound.config))
    return results


def _median_seconds(results: Sequence[SearchResult], block: int) -> float:
    return statistics.median(r.blocks[block].seconds for r in results)


def bench_learned(entities: int, reps: int, seed: int) -> None:
    """`reps` searches each way, interleaved; the search is deterministic, so each run has the same blocks and
    the per-block and total times are medians over the runs."""
    table = dirty_table(entities, 10, attributes=4, error_rate=0.04, seed=seed)
    results = _searches_both_ways(table, reps)
    runs = {learned: rs[0] for learned, rs in results.items()}
    off, on = runs[False], runs[True]
    n = min(len(off.blocks), len(on.blocks))
    rows = [
        {
            "block": i,
            "rows": off.blocks[i].rows,
            "no_learning_s": _median_seconds(results[False], i),
            "learning_s": _median_seconds(results[True], i),
            "no_learning_evals": off.blocks[i].evaluated,
            "learning_evals": on.blocks[i].evaluated,
            "learned_pruned": on.blocks[i].learned_pruned,
        }
        for i in range(n)
    ]
    quarter = max(n // 4, 1)
    late_off = statistics.mean(r["no_learning_s"] for r in rows[-quarter:])
    late_on = statistics.mean(r["learning_s"] for r in rows[-quarter:])
    summary = [
        {
            "learning": str(learned),
            "blocks": len(r.blocks),
            "evaluations": r.evaluations,
            "search_s": statistics.median(x.seconds for x in results[learned]),
            "quality_after": r.score_after,
        }
        for learned, r in runs.items()
    ]
    show("(b) learned pruning", summary)
    fig, ax = plt.subplots(figsize=(7, 4))
    window = max(n // 20, 1)
    for key, label in (("no_learning_s", "no learning"), ("learning_s", "learned pruning")):
        series = pd.Series([r[key] for r in rows]).rolling(window, min_periods=1).mean()
        ax.plot(range(n), series * 1000, label=label)
    ax.set(xlabel="block i", ylabel=f"ms per block (rolling mean of {window})", title="(b) per-block search time")
    ax.legend()
    save_figure(fig, RESULTS / "cleaning-learned.png")
    from rlqopt.cleaning.evaluation import repair_scores

    f1 = {k: repair_scores(table.dirty, r.program.apply(table.dirty), table.clean)["all"].f1 for k, r in runs.items()}
    md = [
        "# (b) Per-block search time with and without learned pruning",
        "",
        f"Measured: {stamp()}.",
        "",
        f"Generated by `.venv/bin/python -m rlqopt.bench.cleaning --part b`: synthetic table of {len(table.dirty)} "
        "rows",
        f"({entities} entities x 10 rows, 4 FD-determined attributes, 4% typos); language = a conditional",
        "assignment per FD plus a find-replace per attribute (8 most frequent values). One round over the same",
        "blocks in the same order; the learned pruner (logistic regression over candidate features) is trained on",
        "the outcomes of the blocks already searched and refitted as data grows. Times are medians of",
        f"{reps} runs each way, interleaved; a block's time is its own search and the pruner's refit, not",
        "applying its program to the table.",
        "",
        *md_table(summary),
        "",
        f"Mean time per block over the last quarter of blocks: {late_off * 1000:.1f} ms without learning,",
        f"{late_on * 1000:.1f} ms with it ({(1 - late_on / late_off) * 100:.0f}% less; the thesis saw about 75%).",
        f"Repair F1 against the clean table: {f1[False]:.3f} without learning, {f1[True]:.3f} with it.",
        "Per-block rows are in cleaning-learned.csv.",
        "",
        "![per-block time](cleaning-learned.png)",
    ]
    write("learned", rows, md)


# -- (c) strategies as the block grows -------------------------------------------------------------------


def bench_strategies(sizes: Sequence[int], budget: int, reps: int, seed: int) -> None:
    rows: list[dict[str, Any]] = []
    strategies: tuple[Strategy, ...] = ("best_first", "bfs", "dfs")
    for size in sizes:
        table = dirty_table(1, size, attributes=3, error_rate=0.15, seed=seed + size)
        bound = bind(table, learned_pruning=False)
        seconds: dict[str, list[float]] = {s: [] for s in strategies}
        found = {}
        for _ in range(reps):  # interleaved: each round runs every strategy once
            for strategy in strategies:
                config = dataclasses.replace(bound.config, k=3, strategy=strategy, max_evals_per_block=budget)
                start = time.perf_counter()
                found[strategy] = search_block(table.dirty, bound.quality, bound.templates, config)
                seconds[strategy].append(time.perf_counter() - start)
        for strategy in strategies:
            program, score, counters = found[strategy]
            rows.append(
                {
                    "block_rows": size,
                    "strategy": strategy,
                    "seconds": statistics.median(seconds[strategy]),
                    "evaluations": counters.evaluated,
                    "hit_budget": counters.evaluated >= budget,
                    "quality": score,
                    "steps": len(program),
                }
            )
        show(f"(c) block of {size} rows", rows[-3:])
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for strategy in ("best_first", "bfs", "dfs"):
        rs = [r for r in rows if r["strategy"] == strategy]
        axes[0].plot([r["block_rows"] for r in rs], [r["seconds"] for r in rs], "o-", label=strategy)
        axes[1].plot([r["block_rows"] for r in rs], [r["quality"] for r in rs], "o-", label=strategy)
    axes[0].set(xscale="log", yscale="log", xlabel="block rows", ylabel="seconds", title="search time (k=3)")
    axes[1].set(xscale="log", xlabel="block rows", ylabel="quality reached", title="quality")
    axes[0].legend()
    save_figure(fig, RESULTS / "cleaning-strategies.png")
    md = [
        "# (c) Best-first vs BFS vs DFS as the block grows",
        "",
        f"Measured: {stamp()}.",
        "",
        "Generated by `.venv/bin/python -m rlqopt.bench.cleaning --part c`: one block (one entity, 3 FD-determined",
        "attributes, 15% typos) of growing size; language = conditional assignment per FD + find-replace per",
        "attribute; k=3; static and dynamic pruning on, learning off. BFS and DFS enumerate every program up to",
        f"length k and stop at {budget} evaluations (`hit_budget`), returning the best program seen (anytime).",
        f"Seconds are medians of {reps} interleaved runs.",
        "",
        *md_table(rows),
        "",
        "![strategies](cleaning-strategies.png)",
    ]
    write("strategies", rows, md)


# -- (d) |Sigma| ----------------------------------------------------------------------------------------------


def bench_sigma(attribute_counts: Sequence[int], entities: int, reps: int, seed: int) -> None:
    rows: list[dict[str, Any]] = []
    for d in attribute_counts:
        table = dirty_table(entities, 10, attributes=d, error_rate=0.04, seed=seed + d)
        results = _searches_both_ways(table, reps)
        for learned in (False, True):
            result = results[learned][0]
            blocks = result.blocks
            nodes_candidates = sum(b.candidates for b in blocks)
            rows.append(
                {
                    "attributes": d,
                    "learning": learned,
                    "sigma_per_block": nodes_candidates / max(len(blocks), 1),
                    "blocks": len(blocks),
                    "evaluations": result.evaluations,
                    "seconds": statistics.median(r.seconds for r in results[learned]),
                    "quality_after": result.score_after,
                }
            )
        show(f"(d) {d} attributes", rows[-2:])
    fig, ax = plt.subplots(figsize=(6, 4))
    for learned, label in ((False, "no learning"), (True, "learned pruning")):
        rs = [r for r in rows if r["learning"] == learned]
        ax.plot([r["sigma_per_block"] for r in rs], [r["seconds"] for r in rs], "o-", label=label)
    ax.set(xlabel="|Sigma|: candidate transformations per block", ylabel="search seconds", title="(d) time vs |Sigma|")
    ax.legend()
    save_figure(fig, RESULTS / "cleaning-sigma.png")
    md = [
        "# (d) Search time against |Sigma|, with and without learning",
        "",
        f"Measured: {stamp()}.",
        "",
        f"Generated by `.venv/bin/python -m rlqopt.bench.cleaning --part d`: {entities} entities x 10 rows, 4% typos, "
        "with",
        "a growing number of FD-determined attributes; each attribute adds an FD, its conditional assignment and",
        "a find-replace template, so the language grows. |Sigma| is measured: candidates proposed per block",
        f"(summed over the nodes expanded in it). One round, best-first, k=3. Seconds: medians of {reps} runs,",
        "interleaved.",
        "",
        *md_table(rows),
        "",
        "![sigma](cleaning-sigma.png)",
    ]
    write("sigma", rows, md)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--part", action="append", choices=["a", "b", "c", "d"], help="run only these parts")
    parser.add_argument("--rows", type=int, default=1_000_000, help="(a) table rows")
    parser.add_argument("--sample-entities", type=int, default=20, help="(a) entities the program is searched on")
    parser.add_argument("--reps", type=int, default=3, help="timed runs per point (median), every part")
    parser.add_argument("--entities", type=int, default=100, help="(b) entities (10 rows each)")
    parser.add_argument("--sizes", type=int, nargs="+", default=[4, 8, 16, 32, 64], help="(c) block rows")
    parser.add_argument("--budget", type=int, default=1500, help="(c) evaluation budget for BFS/DFS")
    parser.add_argument("--attributes", type=int, nargs="+", default=[1, 2, 4, 8], help="(d) attributes")
    parser.add_argument("--sigma-entities", type=int, default=20, help="(d) entities (10 rows each)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    parts: dict[str, Callable[[], None]] = {
        "a": lambda: bench_fusion(args.rows, args.sample_entities, args.reps, args.seed),
        "b": lambda: bench_learned(args.entities, args.reps, args.seed),
        "c": lambda: bench_strategies(args.sizes, args.budget, args.reps, args.seed),
        "d": lambda: bench_sigma(args.attributes, args.sigma_entities, args.reps, args.seed),
    }
    chosen = args.part or list(parts)
    with Progress(console=console, transient=True) as bar:
        task = bar.add_task("cleaning benchmarks", total=len(chosen))
        for part in chosen:
            bar.update(task, description=f"part ({part})")
            t0 = time.perf_counter()
            parts[part]()
            console.print(f"part ({part}) took {time.perf_counter() - t0:.1f}s")
            bar.advance(task)


if __name__ == "__main__":
    main()
