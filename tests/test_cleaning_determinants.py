"""Errors in an FD's left-hand side: the key is repaired to the group the row fits, and the error never
spreads into the row's right-hand values (issue 14 item 3)."""

from __future__ import annotations

import csv
import uuid
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from rlqopt.bench.error_injection import typo
from rlqopt.cleaning import Program, SpecError, compile_sql, parse_spec, search
from rlqopt.cleaning.determinants import lhs_repairs, reliability
from rlqopt.cleaning.expr import conjunction
from rlqopt.cleaning.quality.fd import FunctionalDependency
from rlqopt.cleaning.quality.misplaced import Misplaced
from rlqopt.cleaning.templates import ConditionalAssignTemplate
from rlqopt.connectors.duckdb import DuckDBConnector
from rlqopt.connectors.postgres import PostgresConnector
from rlqopt.server.cli import app
from tests.test_cleaning_equivalence import rows, run_sql

FDS = [FunctionalDependency(("A",), "B"), FunctionalDependency(("A",), "C")]


def grouped_table(groups: int = 40, size: int = 10, seed: int = 5) -> pd.DataFrame:
    """A ⇒ B and A ⇒ C over groups of `size` rows; D varies freely within a group."""
    rng = np.random.default_rng(seed)
    return pd.DataFrame(
        [(f"k{g:03d}", f"b{(g * 7) % groups}", f"c{(g * 11) % groups}", int(rng.integers(100))) for g in range(groups)
         for _ in range(size)],
        columns=["A", "B", "C", "D"],
    )  # fmt: skip


def with_key_errors(clean: pd.DataFrame, seed: int = 9) -> tuple[pd.DataFrame, list[int]]:
    """Typos in A of six rows (new values), and one row whose key became another group's (k012 -> k013)."""
    rng = np.random.default_rng(seed)
    dirty = clean.copy()
    picked = [int(r) for r in rng.choice(np.flatnonzero(clean["A"] != "k012"), 6, replace=False)]
    for r in picked:
        dirty.loc[r, "A"] = typo(str(clean.loc[r, "A"]), rng)
    collided = int(np.flatnonzero(clean["A"] == "k012")[3])
    dirty.loc[collided, "A"] = "k013"
    assert (dirty["A"] != clean["A"]).sum() == 7
    return dirty, [*picked, collided]


def read_csv(path: Path) -> pd.DataFrame:
    with path.open(newline="", encoding="utf-8") as f:
        return pd.DataFrame(list(csv.DictReader(f)))


def test_key_typos_are_repaired_through_the_cli_and_nothing_spreads(tmp_path: Path) -> None:
    clean = grouped_table()
    dirty, wrong = with_key_errors(clean)
    data, out, rules, spec = (tmp_path / name for name in ("data.csv", "out.csv", "rules.txt", "spec.yaml"))
    dirty.to_csv(data, index=False)
    rules.write_text("A ⇒ B\nA ⇒ C\n", encoding="utf-8")
    spec.write_text("fd_file: rules.txt\nlhs_repair: true\n", encoding="utf-8")
    result = CliRunner().invoke(app, ["clean", str(spec), "--csv", str(data), "--out", str(out)])
    assert result.exit_code == 0, result.output
    cleaned = read_csv(out)
    expected = clean.astype(str)
    assert (cleaned.loc[wrong, "A"] == expected.loc[wrong, "A"]).all(), cleaned.loc[wrong]
    assert (cleaned.loc[wrong, ["B", "C"]] == dirty.loc[wrong, ["B", "C"]]).all().all()
    assert (cleaned == expected).all().all()


def test_without_the_key_repair_the_collided_row_takes_the_wrong_groups_values() -> None:
    """What the repair prevents (it is off by default): obeying A ⇒ B, C alone rewrites the row's correct
    B and C."""
    clean = grouped_table()
    dirty, wrong = with_key_errors(clean)
    bound = parse_spec({"constraints": [{"fd": "A ⇒ B"}, {"fd": "A ⇒ C"}]}).bind(dirty)
    repaired = search(dirty, bound.quality, bound.templates, bound.config).program.apply(dirty)
    collided = wrong[-1]
    assert repaired.loc[collided, "B"] == clean.loc[clean["A"] == "k013", "B"].iloc[0] != clean.loc[collided, "B"]


def test_a_protected_row_keeps_its_right_hand_value() -> None:
    df = pd.DataFrame({"A": ["k1"] * 4, "B": ["x", "x", "x", "y"]})
    protect = (conjunction((("A", "k1"), ("B", "y"))),)  # row 3, named by its values
    free = ConditionalAssignTemplate("B", ("A",)).candidates(df, {"B": np.ones(4, dtype=bool)})
    guarded = ConditionalAssignTemplate("B", ("A",), protect).candidates(df, {"B": np.ones(4, dtype=bool)})
    assert {t.value for t in free} == {"x", "y"}  # type: ignore[attr-defined]
    assert {t.value for t in guarded} == {"y"}  # type: ignore[attr-defined]


def test_agreement_on_common_values_proves_nothing() -> None:
    """A near key whose right-hand values most rows share is no evidence of a typo: nothing is moved."""
    df = pd.DataFrame({"A": ["k100"] * 10 + ["k10"] + [f"k2{i:02d}" for i in range(9)], "B": ["x"] * 20})
    assert lhs_repairs(df, [FunctionalDependency(("A",), "B")]) == []


def test_rows_that_disagree_with_their_groups_are_less_reliable() -> None:
    df = grouped_table(groups=5, size=6)
    df.loc[0, ["B", "C"]] = ["zz", "yy"]
    weight = reliability(df, FDS)
    assert weight[0] < 0.5 < weight[1:].min()


def test_lhs_repair_options_are_checked() -> None:
    with pytest.raises(SpecError, match=r"lhs_repair\.significance"):
        parse_spec({"constraints": [{"fd": "A ⇒ B"}], "lhs_repair": {"significance": 0}})
    with pytest.raises(SpecError, match=r"lhs_repair\.colour"):
        parse_spec({"constraints": [{"fd": "A ⇒ B"}], "lhs_repair": {"colour": 1}})


# -- SQL equals the in-memory executor, on both engines ----------------------------------------------------


def engine_case() -> tuple[pd.DataFrame, Program, Misplaced]:
    """Columns named as the equivalence tests type them; missing and empty cells among the right-hand ones."""
    dirty, _ = with_key_errors(grouped_table(groups=16, size=6))
    dirty = dirty.rename(columns={"A": "a", "B": "b"}).assign(n=dirty["C"].str[1:].astype(int)).drop(columns="C")
    dirty.loc[5, "b"] = None
    dirty.loc[7, "b"] = ""
    df = dirty.drop(columns="D").assign(id=range(1, len(dirty) + 1)).astype({"a": object, "b": object})
    fds = [FunctionalDependency(("a",), "b"), FunctionalDependency(("a",), "n")]
    found = lhs_repairs(df, fds)
    assert len(found) == 1 and found[0].repairs
    repairs = found[0].repairs
    return df, Program(repairs), Misplaced(("a",), tuple(r.rule().cond for r in repairs))


def test_key_repairs_sql_equals_pandas_and_misplaced_counts_alike(pg: PostgresConnector) -> None:
    df, program, misplaced = engine_case()
    expected = program.apply(df)
    assert rows(expected) != rows(df) and misplaced.count(df) > 0 and misplaced.count(expected) == 0
    duck = DuckDBConnector(":memory:")
    try:
        for conn in (duck, pg):
            table = f"lhs_{uuid.uuid4().hex[:8]}"
            got = run_sql(conn, df, compile_sql(program, conn.dialect, table=table), table)
            assert rows(got) == rows(expected), conn.dialect
            conn.load_df(table, df)
            try:
                assert misplaced.count_in(conn, table) == misplaced.count(df)
            finally:
                conn.execute(f'DROP TABLE "{table}"')
    finally:
        duck.close()
