"""Hospital repair accuracy: cell-level precision, recall and F1 against clean.csv, with no labelled data.

Each variant is a cleaning spec (constraints only; templates derived from them
unless listed) run through `cleaning.search` on dirty.csv; the program it finds
is scored with the pandas executor and also compiled and run on DuckDB and,
when reachable, PostgreSQL, to check that the SQL leaves the same table.

    .venv/bin/python -m rlqopt.bench.cleaning_hospital           # every variant
    .venv/bin/python -m rlqopt.bench.cleaning_hospital --variant dcs

Writes docs/results/cleaning-hospital.md, .csv (per variant and column) and
cleaning-hospital.png (per-column recall and precision of the best variant).
"""

from __future__ import annotations

import argparse
import csv
import os
import time
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib
import pandas as pd
from rich.console import Console
from rich.table import Table

from rlqopt.bench.engines import available_engines
from rlqopt.bench.results import RESULTS, save_figure, stamp
from rlqopt.cleaning import Program, compile_sql, optimise, parse_spec, search
from rlqopt.cleaning.compile import schedule
from rlqopt.cleaning.evaluation import RepairScores, repair_scores
from rlqopt.cleaning.quality.base import CountingQuality, QualityFunction
from rlqopt.cleaning.search import SearchResult
from rlqopt.connectors import Connector, Settings, quote_ident

matplotlib.use("Agg")
import matplotlib.pyplot as plt

console = Console()

SEARCH = {"k": 3, "gamma": 1.0, "rounds": 4, "learned_pruning": True, "seed": 0}


def variants(hospital_dir: Path) -> dict[str, dict[str, Any]]:
    """The specs compared: the dataset's FD rules as given, its denial constraints, and each of those with
    the formats learned from the columns themselves (`formats: true`; no pattern is written for hospital)."""
    fds = str(hospital_dir / "fd_rules.txt")
    dcs = str(hospital_dir / "dc_rules_holoclean.txt")
    return {
        "fd_rules": {"fd_file": fds, "search": SEARCH},
        "dcs": {"dc_file": dcs, "search": SEARCH},
        "dcs_no_learning": {"dc_file": dcs, "search": {**SEARCH, "learned_pruning": False}},
        "fd_rules_formats": {"fd_file": fds, "formats": True, "search": SEARCH},
        "dcs_formats": {"dc_file": dcs, "formats": True, "search": SEARCH},
    }


def load(hospital_dir: Path) -> tuple[pd.DataFrame, pd.DataFrame]:
    read = {"dtype": str, "keep_default_na": False}
    return pd.read_csv(hospital_dir / "dirty.csv", **read), pd.read_csv(hospital_dir / "clean.csv", **read)  # type: ignore[call-overload]


@dataclass(frozen=True)
class Outcome:
    variant: str
    result: SearchResult
    program: Program
    repaired: pd.DataFrame
    scores: dict[str, RepairScores]
    stages: int
    constraints: QualityFunction


def run_variant(name: str, spec: dict[str, Any], dirty: pd.DataFrame, clean: pd.DataFrame) -> Outcome:
    bound = parse_spec(spec).bind(dirty)
    result = search(dirty, bound.quality, bound.templates, bound.config)
    program = optimise(result.program, dirty)
    repaired = program.apply(dirty)
    scores = repair_scores(dirty, repaired, clean)
    return Outcome(name, result, program, repaired, scores, len(schedule(program)), bound.constraints)


def sql_matches(conn: Connector, program: Program, dirty: pd.DataFrame, repaired: pd.DataFrame) -> bool:
    """Run the compiled program on `conn` and compare every cell with the pandas executor's table."""
    table = f"hospital_{uuid.uuid4().hex[:8]}"
    keyed = dirty.assign(rid=range(len(dirty)))
    conn.load_df(table, keyed)
    try:
        for statement in compile_sql(program, conn.dialect, table=table):
            conn.execute(statement)
        got = conn.fetch_df(f"SELECT * FROM {quote_ident(table)} ORDER BY rid").drop(columns="rid")
    finally:
        conn.execute(f"DROP TABLE {quote_ident(table)}")
    got.index = repaired.index
    return bool((got.astype(str).to_numpy() == repaired.astype(str).to_numpy()).all())


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--variant", action="append", help="run only these variants")
    args = parser.parse_args(argv)
    hospital_dir = Settings().hospital_dir
    if not hospital_dir.is_dir():
        raise SystemExit(f"hospital dataset not found at {hospital_dir} (set RLQOPT_SHARED_DIR)")
    dirty, clean = load(hospital_dir)
    specs = {k: v for k, v in variants(hospital_dir).items() if not args.variant or k in args.variant}
    conns = available_engines(console, "SQL checked")
    outcomes: list[Outcome] = []
    checks: dict[str, dict[str, bool]] = {}
    for name, spec in specs.items():
        t0 = time.perf_counter()
        outcome = run_variant(name, spec, dirty, clean)
        checks[name] = {c.dialect: sql_matches(c, outcome.program, dirty, outcome.repaired) for c in conns}
        outcomes.append(outcome)
        s = outcome.scores["all"]
        console.print(f"{name}: P={s.precision:.3f} R={s.recall:.3f} F1={s.f1:.3f} ({time.perf_counter() - t0:.1f}s)")
    for c in conns:
        c.close()
    report(outcomes, checks, dirty, clean)


def limits(outcomes: list[Outcome], best: Outcome, dirty: pd.DataFrame, clean: pd.DataFrame) -> list[str]:
    """What bounds the scores, computed from the data (clean.csv is used here only to explain, never to search)."""
    lines = ["## What limits it", ""]
    for o in outcomes:
        named = set(o.constraints.attributes())
        uncovered = [c for c in dirty.columns if c not in named and o.scores[c].errors]
        lost = sum(o.scores[c].errors for c in uncovered)
        lines.append(
            f"- `{o.variant}`: {lost} of {o.scores['all'].errors} wrong cells are in attributes no constraint names "
            f"({', '.join(uncovered) or 'none'}): recall can reach at most {1 - lost / o.scores['all'].errors:.3f}."
        )
    broken = [
        f"`{t.name}` ({int(t.count(clean))} cells)"
        for t in best.constraints.terms()
        if isinstance(t, CountingQuality) and t.count(clean) > 0
    ]
    false = {c: best.scores[c].changed - best.scores[c].correct for c in dirty.columns}
    lines.append(
        f"- Constraints that clean.csv itself violates: {', '.join(broken) or 'none'}. Repairing to the majority "
        "therefore makes false changes there."
    )
    lines.append(
        f"- False changes of `{best.variant}` by column: "
        + (", ".join(f"{c} {n}" for c, n in false.items() if n) or "none")
        + f" (of {best.scores['all'].changed - best.scores['all'].correct} in all)."
    )
    missed = {c: best.scores[c].errors - best.scores[c].correct for c in dirty.columns if best.scores[c].errors}
    lines.append(
        "- Wrong cells left by `"
        + best.variant
        + "`: "
        + ", ".join(f"{c} {n}" for c, n in sorted(missed.items(), key=lambda kv: -kv[1]) if n)
        + ". Score and Sample typos that replace a digit by 'x' carry no signal a constraint can use; elsewhere the"
        " misses are rows where the key itself is wrong too, or groups split evenly with no majority."
    )
    return [*lines, ""]


def report(
    outcomes: list[Outcome], checks: dict[str, dict[str, bool]], dirty: pd.DataFrame, clean: pd.DataFrame
) -> None:
    RESULTS.mkdir(parents=True, exist_ok=True)
    table = Table("variant", "P", "R", "F1", "changed", "errors", "steps", "UPDATE stages", "search s", "SQL = pandas")
    for o in outcomes:
        s = o.scores["all"]
        ok = ", ".join(f"{d}: {'yes' if v else 'NO'}" for d, v in checks[o.variant].items())
        table.add_row(
            o.variant, f"{s.precision:.3f}", f"{s.recall:.3f}", f"{s.f1:.3f}", str(s.changed), str(s.errors),
            str(len(o.program)), str(o.stages), f"{o.result.seconds:.1f}", ok,
        )  # fmt: skip
    console.print(table)
    with (RESULTS / "cleaning-hospital.csv").open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["variant", "column", "errors", "changed", "correct", "precision", "recall", "f1"])
        for o in outcomes:
            for col, s in o.scores.items():
                writer.writerow([o.variant, col, s.errors, s.changed, s.correct, s.precision, s.recall, s.f1])
    best = max(outcomes, key=lambda o: o.scores["all"].f1)
    cols = [c for c in dirty.columns if best.scores[c].errors]
    fig, ax = plt.subplots(figsize=(10, 4))
    x = range(len(cols))
    ax.bar([i - 0.2 for i in x], [best.scores[c].recall for c in cols], 0.4, label="recall")
    ax.bar([i + 0.2 for i in x], [best.scores[c].precision for c in cols], 0.4, label="precision")
    ax.set_xticks(list(x), cols, rotation=60, ha="right")
    ax.set_ylim(0, 1.05)
    ax.set_title(f"hospital, variant {best.variant}: per-column repair precision and recall")
    ax.legend()
    save_figure(fig, RESULTS / "cleaning-hospital.png")
    lines = [
        "# Hospital: repair accuracy with no labelled data",
        "",
        f"Measured: {stamp()}.",
        "",
        "Generated by `.venv/bin/python -m rlqopt.bench.cleaning_hospital` (dirty.csv and clean.csv from",
        "`Settings().hospital_dir`; 1000 rows x 19 attributes, 509 wrong cells). Cell-level precision = correct",
        "changes / changes, recall = correct changes / wrong cells. No labels are used: only the constraints",
        "listed per variant. Search: best-first, k=3, gamma=1, patience 1, learned pruning on (unless noted),",
        "edit penalty 0.1, up to 4 rounds.",
        "",
        "| variant | constraints | P | R | F1 | changed | steps | UPDATE stages | evaluations | search s | SQL = pandas"
        " |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    described = {
        "fd_rules": "fd_rules.txt as given (13 FDs)",
        "dcs": "dc_rules_holoclean.txt (the 13 FDs + 2 composite-key DCs)",
        "dcs_no_learning": "as dcs, learned pruning off",
        "fd_rules_formats": "fd_rules.txt + formats learned from every column (no hand-written pattern)",
        "dcs_formats": "the DCs + formats learned from every column (no hand-written pattern)",
    }
    for o in outcomes:
        s = o.scores["all"]
        ok = ", ".join(f"{d} {'yes' if v else 'NO'}" for d, v in checks[o.variant].items())
        lines.append(
            f"| {o.variant} | {described.get(o.variant, '')} | {s.precision:.3f} | {s.recall:.3f} | {s.f1:.3f} | "
            f"{s.changed} | {len(o.program)} | {o.stages} | {o.result.evaluations} | {o.result.seconds:.1f} | {ok} |"
        )
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    lines += [
        "",
        f"`search s` is wall time on a shared {os.cpu_count()}-core machine (load average {load} when written), so",
        "it is noisy from run to run; `evaluations` (candidate programs applied and scored) is exact.",
    ]
    lines += ["", f"Per-column scores for `{best.variant}` (all variants in cleaning-hospital.csv):", ""]
    lines += ["| column | wrong cells | changed | correct | P | R |", "|---|---|---|---|---|---|"]
    for col in dirty.columns:
        s = best.scores[col]
        if s.errors or s.changed:
            lines.append(f"| {col} | {s.errors} | {s.changed} | {s.correct} | {s.precision:.2f} | {s.recall:.2f} |")
    lines += ["", "![per-column precision and recall](cleaning-hospital.png)", ""]
    lines += limits(outcomes, best, dirty, clean)
    (RESULTS / "cleaning-hospital.md").write_text("\n".join(lines) + "\n")
    console.print(f"wrote {RESULTS / 'cleaning-hospital.md'}")


if __name__ == "__main__":
    main()
