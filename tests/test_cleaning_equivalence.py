"""The compiled SQL, on PostgreSQL and DuckDB, leaves the same table as the pandas executor.

Random programs come from hypothesis over a small table with text, integer and
float columns and missing cells (NULL, and empty text, which the engines must
keep apart from NULL); every transformation kind appears, including
statistics (compiled as subqueries, or inlined by the optimiser) and merges
(inlined to key deletes).
"""

from __future__ import annotations

import math
import uuid
from typing import Any

import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rlqopt.cleaning import Program, compile_sql, optimise
from rlqopt.cleaning.expr import plain
from rlqopt.cleaning.transformations import (
    Clip,
    ConditionalAssign,
    Default,
    DeleteRows,
    FindReplace,
    MergeDuplicates,
    RegexNormalise,
    Transformation,
)
from rlqopt.connectors import Connector, quote_ident
from rlqopt.connectors.duckdb import DuckDBConnector
from rlqopt.connectors.postgres import PostgresConnector

TEXT = ["ab", "ax", "b1", "c22", "dd"]
PATTERNS = [(r"([a-z])(\d+)", r"\2\1"), (r"a(.)", r"A\1"), (r"(\d+)", r"n\1")]


def _frame(draw: st.DrawFn) -> pd.DataFrame:
    n = draw(st.integers(3, 12))
    text = st.one_of(st.none(), st.just(""), st.sampled_from(TEXT))
    return pd.DataFrame(
        {
            "id": list(range(1, n + 1)),
            "a": draw(st.lists(text, min_size=n, max_size=n)),
            "b": draw(st.lists(text, min_size=n, max_size=n)),
            "n": draw(st.lists(st.integers(0, 4), min_size=n, max_size=n)),
            "x": draw(st.lists(st.one_of(st.none(), st.sampled_from([0.5, 1.5, 2.0, 8.0])), min_size=n, max_size=n)),
        }
    ).astype({"a": object, "b": object, "x": float})


@st.composite
def steps(draw: st.DrawFn) -> Transformation:
    text = st.sampled_from(TEXT)
    absent = st.sampled_from([None, ""])
    kind = draw(st.sampled_from(["fr", "ca", "clip", "default", "regex", "delete", "merge"]))
    if kind == "fr":
        return FindReplace(draw(st.sampled_from("ab")), draw(st.one_of(absent, text)), draw(st.one_of(absent, text)))
    if kind == "ca":
        attrs = draw(st.lists(st.sampled_from(["a", "b", "n"]), min_size=1, max_size=3, unique=True))
        pairs = tuple((c, draw(st.integers(0, 4)) if c == "n" else draw(st.one_of(absent, text))) for c in attrs)
        target = draw(st.sampled_from([c for c in ("a", "b", "n", "x") if c not in attrs]))
        value: Any = {"n": draw(st.integers(0, 9)), "x": draw(st.sampled_from([1.0, 3.25]))}.get(target, draw(text))
        return ConditionalAssign(pairs, target, value)
    if kind == "clip":
        return Clip(
            draw(st.sampled_from(["n", "x"])), draw(st.sampled_from(["gt", "lt"])), draw(st.sampled_from([1, 2]))
        )
    if kind == "default":
        if draw(st.booleans()):
            return Default("x", draw(st.sampled_from([None, 0.5, 8.0])), "mean")
        return Default(draw(st.sampled_from("ab")), draw(st.one_of(absent, text)), "mode")
    if kind == "regex":
        pattern, repl = draw(st.sampled_from(PATTERNS))
        return RegexNormalise(draw(st.sampled_from("ab")), pattern, repl)
    if kind == "delete":
        return DeleteRows((("n", draw(st.integers(0, 4))),))
    return MergeDuplicates("id", "a", ("b",), draw(st.sampled_from([0.5, 1.0])))


@st.composite
def cases(draw: st.DrawFn) -> tuple[pd.DataFrame, Program]:
    df = _frame(draw)
    return df, Program(tuple(draw(st.lists(steps(), max_size=8))))


def _normal(v: Any) -> Any:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return None
    if isinstance(v, np.generic):
        v = v.item()
    return round(float(v), 9) if isinstance(v, float) else v


def rows(df: pd.DataFrame) -> list[tuple[Any, ...]]:
    ordered = df.sort_values("id")
    return [tuple(_normal(v) for v in row) for row in ordered[sorted(df.columns)].itertuples(index=False, name=None)]


COLUMN_TYPES = {"id": "bigint", "a": "text", "b": "text", "n": "bigint", "x": "double precision"}


def run_sql(conn: Connector, df: pd.DataFrame, statements: list[str], table: str) -> pd.DataFrame:
    """Load `df` into a typed table (an all-NULL column must still be text), run `statements`, read it back.

    Rows go in by COPY of values, not of CSV text, so an empty string stays apart from NULL on PostgreSQL."""
    columns = ", ".join(f"{quote_ident(c)} {COLUMN_TYPES[c]}" for c in df.columns)
    conn.execute(f"CREATE TABLE {quote_ident(table)} ({columns})")
    conn.copy_in(table, list(df.columns), [tuple(plain(v) for v in row) for row in df.itertuples(index=False)])
    try:
        for statement in statements:
            conn.execute(statement)
        return conn.fetch_df(f"SELECT * FROM {quote_ident(table)}")
    finally:
        conn.execute(f"DROP TABLE {quote_ident(table)}")


def _without_merges(program: Program) -> bool:
    return not any(isinstance(s, MergeDuplicates) for s in program)


CHANGED: list[bool] = []


@pytest.fixture(scope="module")
def duck_module() -> Any:
    conn = DuckDBConnector(":memory:")
    yield conn
    conn.close()


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(case=cases())
def test_random_programs_match_pandas(
    case: tuple[pd.DataFrame, Program], duck_module: Any, pg: PostgresConnector
) -> None:
    df, program = case
    cleaned = program.apply(df)
    expected = rows(cleaned)
    CHANGED.append(expected != rows(df))
    inlined = optimise(program, df)
    assert rows(inlined.apply(df)) == expected, "optimiser changed the program's meaning"
    variants = [inlined] + ([program] if _without_merges(program) else [])
    for conn in (duck_module, pg):
        for variant in variants:
            table = f"eq_{uuid.uuid4().hex[:8]}"
            got = run_sql(conn, df, compile_sql(variant, conn.dialect, table=table), table)
            assert rows(got) == expected, f"{conn.dialect} differs for\n{variant}"


def test_random_programs_were_not_trivial() -> None:
    """Guards the generator: most random programs must actually change the table."""
    assert len(CHANGED) >= 30 and sum(CHANGED) >= len(CHANGED) // 3, CHANGED
