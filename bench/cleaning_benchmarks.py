"""AlphaClean as a user runs it, on data it was not built on, beside Baran: cell-level P/R/F1, time, peak RSS.

Every rlqopt run is the real command, ``rlqopt clean SPEC --csv DIRTY --text [--labels FILE]``, in its own
process (this checkout's code, ``python -m rlqopt.server.cli``); its peak RSS is that process's. SPEC names the FD
rules and turns on what is learned from the data alone: ``fd_file: RULES``, ``formats: true`` (learned
formats) and ``value_model: true`` (`cleaning.valuemodel`); no patterns are written. With ``--labels N`` each
case runs once more with N labelled tuples drawn from the clean table (seeded), as ``rlqopt (N labels)``
(``--labels-cases`` names the cases, as ``--baran-cases`` does Baran's). The
cases:

* ``hospital`` and ``adult`` (``--shared-dir``/datasets): their dirty file and published FD rules;
* generated: clean tables made dirty by `bench.error_injection` under each error mix of ``MIXES`` (5% of
  cells), the rules being the FDs that hold on the clean table (at most ``--max-rules``, seeded choice).
  The tables: hospital's and adult's clean files, TPC-H customer ⋈ nation ⋈ region, part and
  supplier ⋈ nation (sf ``--tpch-sf``), and the synthetic IMDB's ``title`` (sf 0.01), each sampled to at most
  ``--rows`` rows.

Baran (PyPI ``raha==1.26`` with its README's API, 20 labelled tuples) runs on the same files in its own
environment (``--baran-venv``, made here with the pins it needs), under ``--baran-timeout``; ``--no-baran``
leaves it out. Scores are per error type where the injector knows the types.

    .venv/bin/python -m rlqopt.bench.cleaning_benchmarks          # docs/results/cleaning-benchmarks.{md,csv,png}
    .venv/bin/python -m rlqopt.bench.cleaning_benchmarks --cases hospital,adult --no-baran
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import duckdb
import numpy as np
import pandas as pd
from rich.console import Console
from rich.table import Table

from rlqopt.bench.error_injection import ERROR_TYPES, FD, MIXES, exact_fds, inject
from rlqopt.bench.results import RESULTS, save_figure, stamp
from rlqopt.cleaning.evaluation import repair_scores

console = Console()
BARAN_PINS = ("raha==1.26", "pandas==2.1.4", "numpy==1.26.4", "scikit-learn==1.3.2", "scipy==1.11.4")
REPO = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Case:
    name: str  # "hospital", or "<table>/<mix>"
    dirty: Path
    clean: Path
    rules: Path
    errors: dict[tuple[int, str], str] | None = None  # (row, column) -> error type, for generated cases


@dataclass(frozen=True)
class Row:
    case: str
    system: str  # "rlqopt" or "baran"
    scope: str  # "all" or an error type
    rows: int
    columns: int
    errors: int
    changed: int
    correct: int
    precision: float
    recall: float
    f1: float
    seconds: float
    peak_rss_mb: float
    status: str  # "ok", "failed: ...", "timeout"


def _read(path: Path) -> pd.DataFrame:
    return pd.read_csv(path, dtype=str, keep_default_na=False)


def _run(cmd: Sequence[str], timeout_s: float) -> Run:
    """Wall seconds, the process's peak RSS in MB, and a status: one process per run, so its RSS is its own."""
    with tempfile.TemporaryFile() as stderr:  # a pipe read only at the end would block a chatty child
        started = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=stderr, cwd=REPO)
        deadline = started + timeout_s
        while True:
            pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
            if pid:
                break
            if time.perf_counter() > deadline:
                proc.kill()
                _, status, usage = os.wait4(proc.pid, 0)
                return Run(time.perf_counter() - started, usage.ru_maxrss / 1024, "timeout")
            time.sleep(0.05)
        seconds = time.perf_counter() - started
        stderr.seek(0)
        err = stderr.read().decode(errors="replace").strip().splitlines()
    code = os.waitstatus_to_exitcode(status)
    return Run(seconds, usage.ru_maxrss / 1024, "ok" if code == 0 else f"failed ({code}): {err[-1] if err else ''}")


@dataclass(frozen=True)
class Run:
    seconds: float
    peak_rss_mb: float
    status: str


def _type_masks(case: Case, dirty: pd.DataFrame) -> dict[str, np.ndarray]:
    """Per injected error type, which cells have it (generated cases only)."""
    cols = {c: j for j, c in enumerate(dirty.columns)}
    out = {}
    for kind in ERROR_TYPES:
        mask = np.zeros(dirty.shape, dtype=bool)
        for (r, c), k in (case.errors or {}).items():
            mask[r, cols[c]] = k == kind
        if mask.any():
            out[kind] = mask
    return out


def _scores(case: Case, system: str, repaired: pd.DataFrame | None, run: Run) -> list[Row]:
    dirty, clean = _read(case.dirty), _read(case.clean)
    base = {"case": case.name, "system": system, "rows": len(dirty), "columns": len(dirty.columns), **asdict(run)}
    if repaired is None:
        nan = float("nan")
        wrong = int((dirty != clean).to_numpy().sum())
        return [Row(scope="all", errors=wrong, changed=0, correct=0, precision=nan, recall=nan, f1=nan, **base)]
    s = repair_scores(dirty, repaired, clean)["all"]
    out = [Row(scope="all", **asdict(s), **base)]  # RepairScores' fields are Row's score columns
    d, rep, c = dirty.to_numpy(), repaired.to_numpy(), clean.to_numpy()
    for kind, mask in _type_masks(case, dirty).items():  # recall on this type; precision is over every change
        errors, fixed = int(mask.sum()), int((mask & (rep == c) & (rep != d)).sum())
        recall = fixed / errors
        f1 = 2 * s.precision * recall / (s.precision + recall) if s.precision + recall else 0.0
        out.append(Row(scope=kind, errors=errors, changed=s.changed, correct=fixed, precision=s.precision,
                       recall=recall, f1=f1, **base))  # fmt: skip
    return out


def _spec(case: Case, work: Path) -> Path:
    """The spec the bench runs: the case's FD rules, and the learned formats and value model."""
    path = work / f"{case.name.replace('/', '-')}.spec.json"
    path.write_text(json.dumps({"fd_file": str(case.rules.resolve()), "formats": True, "value_model": True}))
    return path


def write_labels(case: Case, n: int, seed: int, path: Path) -> Path:
    """`n` tuples of the clean table, drawn with `seed`, as a labels file (``row`` and every named column: an
    unnamed one, such as an exported index, has no name a label could use)."""
    clean = _read(case.clean)
    with case.clean.open(newline="") as fh:
        header = next(csv.reader(fh))
    rows = np.sort(np.random.default_rng(seed).choice(len(clean), size=min(n, len(clean)), replace=False))
    labelled = clean.iloc[rows, [i for i, name in enumerate(header) if name]].copy()
    labelled.insert(0, "row", rows)
    labelled.to_csv(path, index=False)
    return path


def run_rlqopt(case: Case, work: Path, timeout_s: float, labels: int = 0, seed: int = 0) -> list[Row]:
    stem = work / f"{case.name.replace('/', '-')}.rlqopt{labels}"
    out = Path(f"{stem}.csv")
    cmd = [sys.executable, "-m", "rlqopt.server.cli", "clean", str(_spec(case, work).resolve()), "--csv",
           str(case.dirty.resolve()), "--out", str(out.resolve()), "--text"]  # fmt: skip
    if labels:
        cmd += ["--labels", str(write_labels(case, labels, seed, Path(f"{stem}.labels.csv")).resolve())]
    run = _run(cmd, timeout_s)
    repaired = _read(out) if run.status == "ok" and out.is_file() else None
    return _scores(case, f"rlqopt ({labels} labels)" if labels else "rlqopt", repaired, run)


def baran_python(venv: Path) -> Path:
    """The Baran environment's interpreter, made with raha's pins on first use."""
    python = venv / "bin" / "python"
    if not python.exists():
        console.print(f"making the Baran environment in {venv} ({' '.join(BARAN_PINS)})")
        subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
        subprocess.run([str(python), "-m", "pip", "install", "-q", *BARAN_PINS], check=True)
    return python


def run_baran(case: Case, work: Path, python: Path, labels: int, timeout_s: float) -> list[Row]:
    out = work / f"{case.name.replace('/', '-')}.baran.json"
    runner = Path(__file__).with_name("baran_runner.py")
    cmd = [str(python), str(runner), case.name.replace("/", "-"), str(case.dirty), str(case.clean), str(out),
           "--labels", str(labels)]  # fmt: skip
    run = _run(cmd, timeout_s)
    repaired = None
    if run.status == "ok":
        repaired = _read(case.dirty)
        for i, j, value in json.loads(out.read_text()):
            repaired.iat[i, j] = value
    return _scores(case, f"baran ({labels} labels)", repaired, run)


# ---------------------------------------------------------------- cases


def _clean_tables(args: argparse.Namespace) -> dict[str, pd.DataFrame]:
    """The clean tables errors are injected into, each at most ``--rows`` rows (seeded sample)."""
    from rlqopt.workloads.imdb import synth
    from rlqopt.workloads.tpch.data import generate

    tables: dict[str, pd.DataFrame] = {}
    for name in ("hospital", "adult"):
        path = args.shared_dir / "datasets" / name / "clean.csv"
        if path.is_file():
            tables[f"{name}-clean"] = _read(path)
    tpch = generate(args.tpch_sf, args.data_dir / f"tpch-sf{args.tpch_sf:g}".replace(".", "_"), show_progress=False)
    imdb = synth.generate_files(0.01, 0, args.data_dir / "imdb-synth-sf0_01-seed0", show_progress=False)
    con = duckdb.connect()
    queries = {
        "tpch-customer": "SELECT c.*, n_name, r_name FROM read_parquet($c) c JOIN read_parquet($n) n "
                         "ON c_nationkey = n_nationkey JOIN read_parquet($r) r ON n_regionkey = r_regionkey",
        "tpch-part": "SELECT * FROM read_parquet($p)",
        "tpch-supplier": "SELECT s.*, n_name FROM read_parquet($s) s "
                         "JOIN read_parquet($n) n ON s_nationkey = n_nationkey",
        "imdb-title": "SELECT * FROM read_parquet($t)",
    }  # fmt: skip
    params = {"c": str(tpch["customer"]), "n": str(tpch["nation"]), "r": str(tpch["region"]), "p": str(tpch["part"]),
              "s": str(tpch["supplier"]), "t": str(imdb["title"])}  # fmt: skip
    for name, sql in queries.items():
        used = {k: v for k, v in params.items() if f"${k}" in sql}
        tables[name] = con.execute(sql, used).df().astype(object).fillna("").astype(str)  # NULL: missing
    return {n: t.sample(min(len(t), args.rows), random_state=args.seed).reset_index(drop=True) if len(t) > args.rows
            else t for n, t in tables.items()}  # fmt: skip


def _rules(fds: Sequence[FD], path: Path) -> Path:
    path.write_text("".join(f"{fd}\n" for fd in fds))
    return path


def generated_cases(args: argparse.Namespace, work: Path) -> list[Case]:
    cases = []
    rng = np.random.default_rng(args.seed)
    tables = _clean_tables(args)
    for table in args.tables.split(",") if args.tables else []:
        if table not in tables:
            raise SystemExit(f"error: no generated table {table!r}; there are {', '.join(tables)}")
    for table, clean in tables.items():
        if args.tables and table not in args.tables.split(","):
            continue
        found = exact_fds(clean)
        fds = [found[i] for i in sorted(rng.choice(len(found), size=min(args.max_rules, len(found)), replace=False))]
        clean_path = work / f"{table}.clean.csv"
        clean.to_csv(clean_path, index=False)
        for mix_name in args.mixes.split(","):
            mix = MIXES[mix_name]
            injected = inject(clean, mix, fds=fds, seed=args.seed)
            stem = work / f"{table}-{mix_name}"
            injected.dirty.to_csv(f"{stem}.dirty.csv", index=False)
            cases.append(Case(f"{table}/{mix_name}", Path(f"{stem}.dirty.csv"), clean_path,
                              _rules(fds, Path(f"{stem}.rules.txt")), injected.errors))  # fmt: skip
    return cases


def shipped_cases(args: argparse.Namespace) -> list[Case]:
    out = []
    for name in ("hospital", "adult"):
        d = args.shared_dir / "datasets" / name
        if (d / "dirty.csv").is_file():
            out.append(Case(name, d / "dirty.csv", d / "clean.csv", d / "fd_rules.txt"))
        else:
            console.print(f"[yellow]{d} is absent: {name} left out[/yellow]")
    return out


# ---------------------------------------------------------------- report


def write_report(rows: list[Row], args: argparse.Namespace) -> None:
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    with (out / "cleaning-benchmarks.csv").open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(asdict(rows[0])))
        writer.writeheader()
        writer.writerows(asdict(r) for r in rows)
    overall = [r for r in rows if r.scope == "all"]
    lines = ["# Cleaning on data it was not built on", "",
             f"Measured: {stamp()}; `python -m rlqopt.bench.cleaning_benchmarks {' '.join(args.argv)}`.", "",
             "Cell-level precision/recall/F1 against the clean table. rlqopt gets the FD rules and learns formats "
             "and a value model from the table (0 labels, or the labelled tuples named); Baran 20 labelled tuples. "
             "Time and peak RSS per run (its own process).", "",
             "| case | system | rows × cols | P | R | F1 | s | peak RSS MB | status |",
             "|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    lines += [f"| {r.case} | {r.system} | {r.rows} × {r.columns} | {r.precision:.2f} | {r.recall:.2f} | {r.f1:.2f} | "
              f"{r.seconds:.1f} | {r.peak_rss_mb:.0f} | {r.status} |" for r in overall]  # fmt: skip
    typed = [r for r in rows if r.scope != "all"]
    if typed:
        lines += ["", "## Recall per error type (generated cases; precision is over all changes)", "",
                  "| case | system | error type | errors | fixed | R | F1 |",
                  "|---|---|---|---|---|---|---|"]  # fmt: skip
        lines += [f"| {r.case} | {r.system} | {r.scope} | {r.errors} | {r.correct} | {r.recall:.2f} | {r.f1:.2f} |"
                  for r in typed]  # fmt: skip
    (out / "cleaning-benchmarks.md").write_text("\n".join(lines) + "\n")
    _plot(overall, out / "cleaning-benchmarks.png")


def _plot(rows: list[Row], path: Path) -> None:
    import matplotlib.pyplot as plt

    cases = list(dict.fromkeys(r.case for r in rows))
    systems = list(dict.fromkeys(r.system for r in rows))
    fig, ax = plt.subplots(figsize=(max(6, 0.6 * len(cases)), 4))
    width = 0.8 / len(systems)
    for k, system in enumerate(systems):
        f1 = {r.case: r.f1 for r in rows if r.system == system}
        ax.bar([i + k * width for i in range(len(cases))], [f1.get(c, np.nan) for c in cases], width, label=system)
    ax.set_xticks([i + 0.4 - width / 2 for i in range(len(cases))], cases, rotation=60, ha="right", fontsize=7)
    ax.set_ylabel("cell F1")
    ax.set_ylim(0, 1)
    ax.legend(fontsize=8)
    save_figure(fig, path)


def main(argv: Sequence[str] | None = None) -> None:
    from rlqopt.connectors import Settings

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cases", default="hospital,adult,generated")
    parser.add_argument("--rows", type=int, default=5000, help="generated tables are sampled to this many rows")
    parser.add_argument("--max-rules", type=int, default=4)
    parser.add_argument("--tpch-sf", type=float, default=0.1)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--timeout", type=float, default=900.0, help="per run, seconds")
    parser.add_argument("--tables", default="", help="generated tables to use (default all), e.g. tpch-part,imdb-title")
    parser.add_argument("--mixes", default=",".join(MIXES), help="error mixes of the generated cases")
    parser.add_argument("--labels", type=int, default=0, help="also run rlqopt with this many labelled tuples")
    parser.add_argument("--labels-cases", default="", help="cases the labelled run is made on (default all)")
    parser.add_argument("--no-baran", action="store_true")
    parser.add_argument("--baran-cases", default="", help="cases Baran runs on (default all); it is slow")
    parser.add_argument("--baran-labels", type=int, default=20)
    parser.add_argument("--baran-timeout", type=float, default=900.0)
    parser.add_argument("--baran-venv", type=Path, default=Path("data/baran-venv"))
    parser.add_argument("--shared-dir", type=Path, default=Settings().shared_dir)
    parser.add_argument("--data-dir", type=Path, default=Path("data"))
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    args.argv = list(argv) if argv is not None else sys.argv[1:]
    wanted = set(args.cases.split(","))
    unknown = set(args.mixes.split(",")) - set(MIXES)
    if unknown:
        raise SystemExit(f"error: unknown error mixes {sorted(unknown)}; there are {', '.join(MIXES)}")
    work = args.data_dir / "cleaning-benchmarks"
    work.mkdir(parents=True, exist_ok=True)
    cases = [c for c in shipped_cases(args) if c.name in wanted]
    if "generated" in wanted:
        cases += generated_cases(args, work)
    python = None if args.no_baran else baran_python(args.baran_venv)
    rows: list[Row] = []
    table = Table("case", "system", "P", "R", "F1", "s", "RSS MB", "status")
    for case in cases:
        runs = run_rlqopt(case, work, args.timeout)
        if args.labels and (not args.labels_cases or case.name in args.labels_cases.split(",")):
            runs += run_rlqopt(case, work, args.timeout, args.labels, args.seed)
        if python is not None and (not args.baran_cases or case.name in args.baran_cases.split(",")):
            runs += run_baran(case, work, python, args.baran_labels, args.baran_timeout)
        rows += runs
        for r in (r for r in runs if r.scope == "all"):
            table.add_row(r.case, r.system, f"{r.precision:.2f}", f"{r.recall:.2f}", f"{r.f1:.2f}",
                          f"{r.seconds:.1f}", f"{r.peak_rss_mb:.0f}", r.status)  # fmt: skip
            console.print(f"{r.case} {r.system}: F1 {r.f1:.2f} in {r.seconds:.1f} s ({r.status})")
        write_report(rows, args)  # after every case: a run cut short still leaves the cases it finished
    console.print(table)


if __name__ == "__main__":
    main()
