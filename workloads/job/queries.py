"""The JOB query files: ``<name>.sql`` in one directory, e.g. ``1a.sql`` … ``33c.sql`` (113 queries)."""

from __future__ import annotations

import re
from pathlib import Path

import sqlglot

from rlqopt.connectors.base import ConfigError, Dialect
from rlqopt.connectors.settings import Settings

_NAME = re.compile(r"^(?P<number>\d+)(?P<variant>[a-z])$")


def sort_key(name: str) -> tuple[int, str]:
    """Natural order: 1a, 1b, …, 2a, …, 10a (not the lexicographic 10a before 1a)."""
    match = _NAME.match(name)
    if match is None:
        raise ValueError(f"not a JOB query name: {name!r} (expected a number and a letter, like '13d')")
    return int(match["number"]), match["variant"]


def default_dir() -> Path:
    return Settings().job_dir


def for_dialect(sql_text: str, dialect: Dialect) -> str:
    """The JOB text as `dialect` accepts it.

    The files are PostgreSQL; DuckDB reserves ``at``, which four queries use as the alias of
    aka_title, so for DuckDB the query is transpiled by sqlglot (which quotes it).
    """
    if dialect == "postgres":
        return sql_text
    return sqlglot.transpile(sql_text, read="postgres", write=dialect)[0]


def load_queries(directory: Path | None = None, dialect: Dialect = "postgres") -> dict[str, str]:
    """Query name -> SQL text, in natural order, from `directory` (default: ``$RLQOPT_SHARED_DIR/workloads/job``).

    The text is the file's own for PostgreSQL, and made acceptable to DuckDB with ``dialect="duckdb"``.
    """
    directory = Path(directory) if directory is not None else default_dir()
    if not directory.is_dir():
        raise ConfigError(
            f"JOB query directory not found: {directory} "
            "(set RLQOPT_SHARED_DIR to the folder holding workloads/job/, or pass the directory explicitly)"
        )
    found = {p.stem: p for p in directory.glob("*.sql") if _NAME.match(p.stem)}
    if not found:
        raise ConfigError(f"no JOB query files (like 1a.sql) in {directory} (check RLQOPT_SHARED_DIR)")
    texts = {name: found[name].read_text().strip().rstrip(";").strip() for name in sorted(found, key=sort_key)}
    return {name: for_dialect(text, dialect) for name, text in texts.items()}
