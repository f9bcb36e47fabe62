"""Load a generated user database into an engine and write its queries as one ``;``-separated file.

    .venv/bin/python -m rlqopt.workloads.generated --engine duckdb --database data/generated.duckdb --seed 0 --out q.sql
    .venv/bin/python -m rlqopt.workloads.generated --engine postgres --dsn postgresql://postgres@127.0.0.1/gen \\
        --scale 0.1

The file is what ``rlqopt workload import NAME --queries PATH`` takes.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from rlqopt.connectors.factory import connect
from rlqopt.connectors.settings import Settings
from rlqopt.workloads.generated.workload import BENCH_SCALE, generate_database


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--engine", choices=["duckdb", "postgres"], required=True)
    parser.add_argument("--database", type=Path, help="DuckDB file (default: RLQOPT_DUCKDB_PATH)")
    parser.add_argument("--dsn", help="PostgreSQL DSN (default: RLQOPT_PG_DSN)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--scale", type=float, default=BENCH_SCALE)
    parser.add_argument("--tables", type=int, help="number of tables (default: 5 to 12, drawn from the seed)")
    parser.add_argument("--templates", type=int, default=14)
    parser.add_argument("--per-template", type=int, default=3)
    parser.add_argument("--data-dir", type=Path, help="Parquet cache (default: under RLQOPT_DATA_DIR)")
    parser.add_argument("--out", type=Path, required=True, help="where to write the ;-separated queries")
    args = parser.parse_args(argv)
    settings = Settings().model_copy(
        update={"backend": args.engine, **({"duckdb_path": args.database} if args.database else {}),
                **({"pg_dsn": args.dsn} if args.dsn else {})}
    )  # fmt: skip
    if args.engine == "duckdb":
        settings.duckdb_path.parent.mkdir(parents=True, exist_ok=True)
    conn = connect(settings)
    try:
        workload = generate_database(
            conn, args.seed, args.scale, tables=args.tables, templates=args.templates,
            per_template=args.per_template, cache_dir=args.data_dir, show_progress=True,
        )  # fmt: skip
    finally:
        conn.close()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(workload.statements())
    for table in workload.load.tables:
        print(f"{table.table}: {table.rows:,} rows")
    print(f"loaded in {workload.load.total_seconds:.1f} s; {len(workload.queries)} queries -> {args.out}")
    print(f"fingerprint {workload.fingerprint}")


if __name__ == "__main__":
    main()
