"""The entry point for scripts and benchmarks: a generated user database loaded into an engine, with its queries.

`generate_database(connector, seed, scale)` draws the schema, generates (or reuses) its Parquet files,
loads them with keys, indexes and ANALYZE, and draws the query workload from the data. Everything is
a function of (seed, scale, GENERATOR_VERSION), which the fingerprint names together with the
schema and the query texts, so a benchmark can say which database it measured.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

from rlqopt.connectors.base import Connector
from rlqopt.connectors.settings import Settings
from rlqopt.workloads.generated import data
from rlqopt.workloads.generated.data import GENERATOR_VERSION
from rlqopt.workloads.generated.queries import GeneratedQuery, generate_queries
from rlqopt.workloads.generated.schema import Schema, random_schema
from rlqopt.workloads.loading import LoadReport

# The benchmark scale: a native pass over the default 42 queries took 12 s (seed 1) and 44 s (seed 2) on
# PostgreSQL on the shared 2-core machine; seed 0 has native plans past 300 s there (docs/workloads.md).
BENCH_SCALE = 1.0


@dataclass(frozen=True)
class GeneratedWorkload:
    seed: int
    scale: float
    schema: Schema
    queries: dict[str, GeneratedQuery]
    fingerprint: str
    load: LoadReport

    def statements(self) -> str:
        """The queries as one file of ``;``-separated statements: what ``rlqopt workload import --queries`` reads."""
        return "".join(f"{q.sql};\n\n" for q in self.queries.values())


def default_cache_dir(seed: int, scale: float) -> Path:
    return Settings().data_dir / f"generated-seed{seed}-scale{scale:g}".replace(".", "_")


def fingerprint(seed: int, scale: float, schema: Schema, queries: dict[str, GeneratedQuery]) -> str:
    digest = hashlib.sha256(f"{GENERATOR_VERSION}\n{seed}\n{scale!r}\n{schema!r}\n".encode())
    for q in queries.values():
        digest.update(f"{q.name}\n{q.sql}\n".encode())
    return digest.hexdigest()[:16]


def generate_database(
    connector: Connector,
    seed: int,
    scale: float,
    *,
    tables: int | None = None,
    templates: int = 14,
    per_template: int = 3,
    cache_dir: Path | None = None,
    show_progress: bool = False,
) -> GeneratedWorkload:
    """Load the database of `seed` at `scale` into `connector` (replacing its tables) and draw its queries.

    Parquet files are cached in `cache_dir` (default: ``$RLQOPT_DATA_DIR/generated-seed<seed>-scale<scale>``)
    and reused while the seed, scale, schema and generator version match.
    """
    schema = random_schema(seed, tables)
    files = data.generate_files(schema, seed, scale, cache_dir or default_cache_dir(seed, scale))
    report = data.load_generated(connector, schema, files, show_progress=show_progress)
    queries = generate_queries(schema, data.read_files(files), seed, templates=templates, per_template=per_template)
    return GeneratedWorkload(seed, scale, schema, queries, fingerprint(seed, scale, schema, queries), report)
