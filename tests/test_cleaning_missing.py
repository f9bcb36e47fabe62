"""Missing cells (NULL or empty) are no evidence: they form no FD group, count as no violation, are never
filled and never written; the engines' SQL counts agree with pandas on data that holds them."""

from __future__ import annotations

import uuid
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from rlqopt.cleaning import Program, compile_sql, parse_spec, search
from rlqopt.cleaning.compile import schedule
from rlqopt.cleaning.expr import Stat, missing, plain
from rlqopt.cleaning.quality import Domain, FunctionalDependency, parse_dc, parse_fd
from rlqopt.cleaning.quality import Pattern as PatternQ
from rlqopt.cleaning.templates import ConditionalAssignTemplate, DefaultTemplate, FindReplaceTemplate
from rlqopt.cleaning.transformations import ConditionalAssign, FindReplace
from rlqopt.connectors import quote_ident
from rlqopt.connectors.duckdb import DuckDBConnector
from rlqopt.connectors.postgres import PostgresConnector
from rlqopt.server.cli import app


def _frame() -> pd.DataFrame:
    # k=a: x, x, y and two missing -> one violation; k=b: z and missing -> none;
    # k=c: a missing majority and one w -> none; a missing k never groups
    return pd.DataFrame(
        {
            "k": ["a", "a", "a", "a", "a", "b", "b", "c", "c", "c", "c", "", None],
            "v": ["x", "x", "y", "", None, "z", "", "", "", None, "w", "q", "r"],
            "n": [1.0, 2.0, 3.0, 4.0, np.nan, 6.0, 7.0, 8.0, 9.0, 10.0, 11.0, 12.0, 13.0],
        }
    ).astype({"k": object, "v": object})


def test_missing_is_null_or_empty_text_but_never_a_number() -> None:
    assert missing(pd.Series(["a", "", None, " "], dtype=object)).tolist() == [False, True, True, False]
    assert missing(pd.Series([0.0, np.nan])).tolist() == [False, True]


def test_missing_cells_neither_vote_nor_count_as_violations() -> None:
    df = _frame()
    fd = parse_fd("k ⇒ v")
    assert fd.count(df) == 1
    blamed = fd.violations(df)["v"]
    assert np.flatnonzero(blamed).tolist() == [0, 1, 2]
    assert [g.tolist() for g in fd.violating_groups(df)] == [[0, 1, 2]]
    dc = parse_dc("t1&t2&EQ(t1.k,t2.k)&IQ(t1.v,t2.v)")
    assert dc.count(df) == 1
    general = parse_dc("t1&t2&EQ(t1.k,t2.k)&IQ(t1.v,t2.v)&LT(t1.n,t2.n)")
    assert general.as_fd() is None
    # only the k=a rows with v present: (x@1, y@3) and (x@2, y@3)
    assert len(general.violating_pairs(df)) == 2
    assert Domain("v", ("x", "z")).count(df) == 4  # y, w, q, r; no missing cell
    assert PatternQ("v", "[xyz]").count(df) == 3


def test_templates_never_fill_or_write_a_missing_cell() -> None:
    df = _frame()
    everywhere = {c: np.ones(len(df), dtype=bool) for c in df.columns}
    for template in (FindReplaceTemplate("v"), ConditionalAssignTemplate("v", ("k",)), DefaultTemplate("v", "mode")):
        for step in template.candidates(df, everywhere):
            after = step.apply(df)
            was, now = missing(df["v"]), missing(after["v"])
            assert (now == was).all(), step.describe()
    ca = ConditionalAssignTemplate("v", ("k",)).candidates(df, everywhere)
    assert {s.when for s in ca if isinstance(s, ConditionalAssign)} == {(("k", "a"),)}


def test_conditional_assign_leaves_missing_targets_missing() -> None:
    df = _frame()
    after = ConditionalAssign((("k", "c"),), "v", "w").apply(df)
    assert missing(after["v"]).tolist() == missing(df["v"]).tolist()
    assert after["v"].tolist()[7:9] == ["", ""] and after["v"][10] == "w"


def test_mode_skips_missing_values() -> None:
    s = pd.DataFrame({"v": ["", "", "", "a", "b", "a", None]})
    assert Stat("v", "mode", None).evaluate(s) == "a"


def test_search_repairs_the_one_wrong_cell_and_touches_no_missing_one() -> None:
    df = _frame()
    spec = parse_spec({"constraints": [{"fd": "k ⇒ v"}]}).bind(df)
    result = search(df, spec.quality, spec.templates, spec.config)
    cleaned = result.program.apply(df)
    changed = [i for i, (a, b) in enumerate(zip(df["v"], cleaned["v"], strict=True)) if plain(a) != plain(b)]
    assert changed == [2] and cleaned["v"][2] == "x"
    assert missing(cleaned["v"]).tolist() == missing(df["v"]).tolist()


def test_cli_keeps_empty_cells_empty(tmp_path: Path) -> None:
    rows = ["k,v", "a,x", "a,x", "a,", "a,y", "c,", "c,", "c,w", ",q"]
    data = tmp_path / "d.csv"
    data.write_text("\n".join(rows) + "\n")
    spec = tmp_path / "fds.txt"
    spec.write_text("k => v\n")
    out = tmp_path / "out.csv"
    result = CliRunner().invoke(app, ["clean", str(spec), "--csv", str(data), "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert out.read_text().splitlines() == ["k,v", "a,x", "a,x", "a,", "a,x", "c,", "c,", "c,w", ",q"]


def test_sql_counts_equal_pandas_counts_with_missing_cells(pg: PostgresConnector) -> None:
    df = _frame()
    functions = [
        parse_fd("k ⇒ v"),
        FunctionalDependency(("k", "n"), "v"),
        parse_dc("t1&t2&EQ(t1.k,t2.k)&IQ(t1.v,t2.v)&LT(t1.n,t2.n)"),
        Domain("v", ("x", "z")),
        PatternQ("v", "[xyz]"),
    ]
    duck = DuckDBConnector(":memory:")
    for conn in (duck, pg):
        table = f"m_{uuid.uuid4().hex[:8]}"
        conn.execute(f"CREATE TABLE {quote_ident(table)} (k text, v text, n double precision)")
        conn.copy_in(table, list(df.columns), [tuple(plain(v) for v in row) for row in df.itertuples(index=False)])
        try:
            for f in functions:
                assert f.count_in(conn, table) == f.count(df), (conn.dialect, f.name)
            program = Program((ConditionalAssign((("k", "c"),), "v", "w"),))
            for statement in compile_sql(program, conn.dialect, table=table):
                conn.execute(statement)
            got = conn.fetch_df(f"SELECT v FROM {quote_ident(table)} ORDER BY n NULLS FIRST")
            expected = program.apply(df).sort_values("n", na_position="first")["v"]
            assert [plain(v) for v in got["v"]] == [plain(v) for v in expected]
        finally:
            conn.execute(f"DROP TABLE {quote_ident(table)}")
    duck.close()


@pytest.mark.parametrize("value", ["", None])
def test_fd_group_of_only_missing_values_is_clean(value: str | None) -> None:
    df = pd.DataFrame({"k": ["a", "a", "a"], "v": [value, value, "x"]}).astype(object)
    assert parse_fd("k ⇒ v").count(df) == 0


def test_assignments_to_one_target_still_fuse_unless_a_step_blanks_it() -> None:
    fused = Program(tuple(ConditionalAssign((("k", key),), "v", value) for key, value in [("a", "x"), ("b", "z")]))
    assert len(schedule(fused)) == 1
    blanking = Program((FindReplace("v", "y", ""), ConditionalAssign((("k", "a"),), "v", "x")))
    assert len(schedule(blanking)) == 2
    df = _frame()
    for program in (fused, blanking):
        duck = DuckDBConnector(":memory:")
        duck.execute("CREATE TABLE t (k text, v text, n double precision)")
        duck.copy_in("t", list(df.columns), [tuple(plain(v) for v in row) for row in df.itertuples(index=False)])
        for statement in compile_sql(program, "duckdb", table="t"):
            duck.execute(statement)
        got = duck.fetch_df("SELECT v FROM t ORDER BY n NULLS FIRST")["v"]
        expected = program.apply(df).sort_values("n", na_position="first")["v"]
        assert [plain(v) for v in got] == [plain(v) for v in expected]
        duck.close()
