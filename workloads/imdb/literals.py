"""The JOB queries' filter literals, as the generator uses them: what they select, and what nothing selects.

The generator plants the literals (`harvest` collects them from the 113 queries) where the real IMDB has
them, and draws the heavy series' rows from values no literal matches.
"""

from __future__ import annotations

import re

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from rlqopt.workloads.imdb.harvest import Filter


def _witness(pattern: str) -> str:
    """A readable string matching a LIKE pattern: inner wildcards become spaces, outer ones vanish."""
    return " ".join(pattern.replace("_", "x").replace("%", " ").split())


def literals(filters: list[Filter], table: str, column: str, *, context: str | None = None) -> list[str]:
    """Distinct positive literals (= and IN values, LIKE witnesses) the JOB queries use on table.column."""
    found: dict[str, None] = {}
    for f in filters:
        if f.table != table or f.column != column or f.op.startswith("not") or f.op == "<>":
            continue
        if context is not None and context not in (f.context or []):
            continue
        for v in f.values:
            found[_witness(v) if f.op == "like" else v] = None
    return list(found)


def unmatched(values: pa.Array, filters: list[Filter], table: str, column: str) -> np.ndarray:
    """Indices of the `values` that no JOB filter on table.column (=, IN or LIKE) selects."""
    hit = np.zeros(len(values), dtype=bool)
    for f in filters:
        if f.table == table and f.column == column and f.op in ("=", "in", "like"):
            for v in f.values:
                match = pc.match_like(values, v) if f.op == "like" else pc.equal(values, v)
                hit |= pc.fill_null(match, False).to_numpy(zero_copy_only=False)
    return np.flatnonzero(~hit)


def like(pattern: str, text: str) -> bool:
    """SQL LIKE, for checking generated names against the queries' patterns."""
    regex = "".join(".*" if c == "%" else "." if c == "_" else re.escape(c) for c in pattern)
    return re.fullmatch(regex, text, flags=re.DOTALL) is not None
