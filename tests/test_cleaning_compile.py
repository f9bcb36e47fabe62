"""Programs: printing, JSON, the optimiser, and how the compiler fuses steps into UPDATE stages."""

from __future__ import annotations

import pandas as pd
import pytest

from rlqopt.cleaning import CompileError, Program, SpecError, compile_sql, compile_unfused, optimise
from rlqopt.cleaning.compile import schedule
from rlqopt.cleaning.transformations import (
    Clip,
    ConditionalAssign,
    Default,
    DeleteRows,
    FindReplace,
    MergeDuplicates,
    RegexNormalise,
)
from rlqopt.connectors.duckdb import DuckDBConnector

FRAME = pd.DataFrame(
    {
        "id": [1, 2, 3, 4],
        "name": ["ann", "anne", "bob", "bob"],
        "city": ["nyc", "nyx", "sf", "sf"],
        "n": [1, 50, 3, 4],
        "x": [1.0, 9.0, None, 2.0],
    }
).astype({"name": object, "city": object})


def test_program_prints_and_round_trips_through_json() -> None:
    program = Program(
        (
            FindReplace("city", "nyx", "nyc"),
            ConditionalAssign((("name", "bob"), ("n", 3)), "city", "la"),
            Clip("n", "gt", 10),
            Default("x", None, "mean"),
            RegexNormalise("name", r"(a)n+e?", r"\1n"),
            DeleteRows((("name", "zed"),)),
            MergeDuplicates("id", "city", ("name",), 0.7),
        )
    )
    text = str(program)
    assert text.splitlines()[0] == "  1. find_replace(city: 'nyx' -> 'nyc')"
    assert "if name = 'bob' AND n = 3: city := 'la' (where present)" in text
    assert Program.from_json(program.to_json()) == program


def test_bad_program_json_names_the_step() -> None:
    with pytest.raises(SpecError, match=r"program.steps\[1\].*unknown transformation 'explode'"):
        Program.from_json({"steps": [{"op": "clip", "attr": "n", "side": "gt", "bound": 1}, {"op": "explode"}]})


def test_independent_steps_fuse_into_one_update() -> None:
    program = Program(
        (
            FindReplace("city", "nyx", "nyc"),
            FindReplace("city", "sf", "san francisco"),  # reads city, but cannot see the first edit
            ConditionalAssign((("name", "bob"),), "n", 0),
            Clip("x", "gt", 5.0),
        )
    )
    statements = compile_sql(program, "duckdb", table="t")
    assert len(statements) == 1 and statements[0].startswith('UPDATE "t" SET')
    assert len(compile_unfused(program, "duckdb", table="t")) == 4


def test_read_after_write_starts_a_new_stage() -> None:
    program = Program(
        (
            ConditionalAssign((("name", "anne"),), "city", "nyc"),
            ConditionalAssign((("city", "nyc"),), "n", 7),  # must see the city just written
        )
    )
    assert [len(s) for s in schedule(program)] == [1, 1]
    conn = DuckDBConnector(":memory:")
    conn.load_df("t", FRAME)
    for statement in compile_sql(program, "duckdb", table="t"):
        conn.execute(statement)
    assert conn.fetch("SELECT n FROM t ORDER BY id").rows == [(7,), (7,), (3,), (4,)]
    assert program.apply(FRAME)["n"].tolist() == [7, 7, 3, 4]


def test_find_replace_chains_that_feed_each_other_are_not_fused() -> None:
    # a -> b then b -> c: the second must see the first's output
    program = Program((FindReplace("city", "nyx", "nyc"), FindReplace("city", "nyc", "new york")))
    assert len(schedule(program)) == 2
    assert program.apply(FRAME)["city"].tolist()[:2] == ["new york", "new york"]


def test_merges_must_be_inlined_before_compiling() -> None:
    program = Program((MergeDuplicates("id", "city", ("name",), 0.7),))
    with pytest.raises(CompileError, match="inline it with optimise"):
        compile_sql(program, "postgres", table="t")
    inlined = optimise(program, FRAME)
    assert str(inlined) == "  1. delete where id in (4)"
    assert inlined.apply(FRAME)["id"].tolist() == [1, 2, 3]


def test_optimiser_inlines_statistics_and_drops_noops() -> None:
    program = Program(
        (
            Default("x", None, "mean"),
            FindReplace("city", "la", "sf"),  # touches nothing
            Default("name", "anne", "mode"),
        )
    )
    inlined = optimise(program, FRAME)
    assert inlined.steps == (FindReplace("x", None, 4.0), FindReplace("name", "anne", "bob"))
    pd.testing.assert_frame_equal(inlined.apply(FRAME), program.apply(FRAME))
