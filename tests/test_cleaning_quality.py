"""Quality functions: hand-checked counts and cells, and the same counts computed as SQL on both engines."""

from __future__ import annotations

import uuid

import numpy as np
import pandas as pd
import pytest

from rlqopt.cleaning.quality import (
    Correlation,
    Domain,
    EditPenalty,
    FunctionalDependency,
    MADOutlier,
    ModelAccuracy,
    NumericRange,
    Product,
    WeightedSum,
    ZScoreOutlier,
    parse_dc,
    parse_fd,
    type_check,
)
from rlqopt.cleaning.quality import Pattern as PatternQ
from rlqopt.connectors import quote_ident
from rlqopt.connectors.duckdb import DuckDBConnector
from rlqopt.connectors.postgres import PostgresConnector


@pytest.fixture(scope="module")
def frame() -> pd.DataFrame:
    return pd.DataFrame(
        {
            "zip": ["1", "1", "1", "2", "2", None, None],
            "city": ["a", "a", "b", "c", "d", "e", "e"],
            "state": ["x", "x", "x", "y", "y", "z", "w"],
            "code": ["12", "1a", "7", None, "33", "4", "x9"],
            "v": [1.0, 2.0, 3.0, 2.5, 2.0, 1.5, 100.0],
            "w": [2.0, 4.1, 6.0, 5.0, 4.0, 3.0, 0.0],
        }
    )


def test_fd_counts_minority_rows_and_blames_whole_groups(frame: pd.DataFrame) -> None:
    fd = parse_fd("zip ⇒ city")
    # zip 1: a,a,b -> 1 minority; zip 2: c,d -> 1; rows with a NULL zip form no group and are never blamed
    assert fd.count(frame) == 2
    assert fd.score(frame) == pytest.approx(1 - 2 / 7)
    assert fd.violations(frame)["city"].tolist() == [True, True, True, True, True, False, False]


def test_composite_fd_and_dc_forms_agree(frame: pd.DataFrame) -> None:
    fd = parse_fd("zip, state => city")
    dc = parse_dc("t1&t2&EQ(t1.zip,t2.zip)&EQ(t1.state,t2.state)&IQ(t1.city,t2.city)")
    assert fd.lhs == ("zip", "state")
    assert dc.as_fd() is not None
    assert fd.count(frame) == dc.count(frame) == 2


def test_general_dc_counts_ordered_pairs(frame: pd.DataFrame) -> None:
    # same state but v ordered against w: pairs (t1, t2) with t1.v < t2.v and t1.w > t2.w
    dc = parse_dc("t1&t2&EQ(t1.state,t2.state)&LT(t1.v,t2.v)&GT(t1.w,t2.w)")
    assert dc.as_fd() is None
    # state x: (v,w) = (1,2), (2,4.1), (3,6) is monotone -> 0; state y: (2.5,5),(2,4) -> monotone -> 0
    assert dc.count(frame) == 0
    swapped = frame.assign(w=[6.0, 4.1, 2.0, 5.0, 4.0, 3.0, 0.0])
    assert dc.count(swapped) == 3
    assert dc.violations(swapped)["v"][:3].all()


def test_cell_checks(frame: pd.DataFrame) -> None:
    assert Domain("state", ("x", "y")).count(frame) == 2
    assert PatternQ("code", r"\d+").count(frame) == 2  # '1a', 'x9'; NULL is not a violation
    assert type_check("code", "int", ignore=("x9",)).count(frame) == 1
    assert NumericRange("v", 1.0, 3.0).count(frame) == 1
    assert ZScoreOutlier("v", 2.0).violations(frame)["v"].tolist() == [False] * 6 + [True]
    assert MADOutlier("v", 3.0).count(frame) == 1


def test_correlation_and_model_accuracy() -> None:
    rng = np.random.default_rng(0)
    x = rng.normal(size=200)
    df = pd.DataFrame({"x": x, "y": 2 * x + rng.normal(scale=0.1, size=200)})
    assert Correlation("x", "y", 0.9).score(df) == 1.0
    broken = df.copy()
    broken.loc[:9, "y"] = 50.0
    corr = Correlation("x", "y", 0.9)
    assert corr.score(broken) < 0.5
    assert corr.violations(broken)["y"][:10].all()
    labels = pd.DataFrame({"f": np.repeat(["p", "q"], 60), "label": np.repeat(["A", "B"], 60)})
    model = ModelAccuracy("label", ("f",))
    assert model.score(labels) == 1.0
    noisy = labels.copy()
    noisy.loc[[0, 5, 70], "label"] = ["B", "B", "A"]
    assert model.score(noisy) == pytest.approx(1 - 3 / 120)
    assert set(np.flatnonzero(model.violations(noisy)["label"])) == {0, 5, 70}


def test_edit_penalty_and_composition(frame: pd.DataFrame) -> None:
    penalty = EditPenalty(frame)
    assert penalty.score(frame) == 1.0
    edited = frame.copy()
    edited.loc[0, "city"] = "b"  # one character of one: cost 1
    edited.loc[1, "code"] = "12"  # '1a' -> '12': cost 1/2
    assert penalty.cost(edited) == pytest.approx(1.5)
    assert penalty.cost(edited.drop(index=[6])) == pytest.approx(2.5)
    fd = parse_fd("zip ⇒ city")
    total = WeightedSum(((3.0, fd), (1.0, penalty)))
    assert total.score(edited) == pytest.approx((3 * fd.score(edited) + penalty.score(edited)) / 4)
    prod = Product((fd, Domain("state", ("x", "y"))))
    assert prod.score(frame) == pytest.approx(fd.score(frame) * (1 - 2 / 7))
    assert set(prod.violations(frame)) == {"zip", "city", "state"}


def test_sql_counts_equal_pandas_counts(frame: pd.DataFrame, pg: PostgresConnector) -> None:
    functions = [
        parse_fd("zip ⇒ city"),
        parse_fd("zip,state ⇒ city"),
        parse_dc("t1&t2&EQ(t1.state,t2.state)&LT(t1.v,t2.v)&GT(t1.w,t2.w)"),
        Domain("state", ("x", "y")),
        PatternQ("code", r"\d+", ("x9",)),
        NumericRange("v", 1.0, 3.0),
        ZScoreOutlier("v", 2.0),
        MADOutlier("v", 3.0),
    ]
    swapped = frame.assign(w=[6.0, 4.1, 2.0, 5.0, 4.0, 3.0, 0.0])
    duck = DuckDBConnector(":memory:")
    for conn in (duck, pg):
        table = f"q_{uuid.uuid4().hex[:8]}"
        conn.execute(
            f"CREATE TABLE {quote_ident(table)} (zip text, city text, state text, code text, v double precision, "
            "w double precision)"
        )
        conn.load_df(table, swapped)
        try:
            for f in functions:
                assert f.count_in(conn, table) == f.count(swapped), (conn.dialect, f.name)
                assert f.measure(conn, table) == pytest.approx(f.score(swapped)), (conn.dialect, f.name)
            corr = Correlation("v", "w", 0.5)
            assert corr.measure(conn, table) == pytest.approx(corr.score(swapped))
            both = WeightedSum(((2.0, functions[0]), (1.0, functions[3])))
            assert both.measure(conn, table) == pytest.approx(both.score(swapped))
        finally:
            conn.execute(f"DROP TABLE {quote_ident(table)}")
    duck.close()


def test_fd_blocks_are_violating_groups(frame: pd.DataFrame) -> None:
    groups = FunctionalDependency(("zip",), "city").violating_groups(frame)
    assert sorted(map(list, groups)) == [[0, 1, 2], [3, 4]]


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("zip city", "malformed FD"),
        ("zip ⇒ ", "malformed FD"),
        ("zip ⇒ city, state", "one attribute on the right"),
        ("city ⇒ city", "trivial FD"),
    ],
)
def test_malformed_fds_are_named(text: str, fragment: str) -> None:
    with pytest.raises(ValueError, match=fragment):
        parse_fd(text)


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("EQ(t1.a,t2.a)&IQ(t1.b,t2.b)", "must start with"),
        ("t1&t2&EQ(t1.a,t2.a)&XX(t1.b,t2.b)", "malformed predicate 'XX"),
        ("t1&t2&EQ(t1.a,t2.a)", "needs at least one IQ"),
    ],
)
def test_malformed_dcs_are_named(text: str, fragment: str) -> None:
    with pytest.raises(ValueError, match=fragment):
        parse_dc(text)


def test_functions_declare_how_they_decompose() -> None:
    assert parse_fd("a ⇒ b").separability == "pair"
    assert parse_dc("t1&t2&EQ(t1.a,t2.a)&IQ(t1.b,t2.b)").separability == "pair"
    assert Domain("a", ("x",)).separability == "cell"
    assert Correlation("a", "b").separability == "table"
    assert ModelAccuracy("a", ("b",)).separability == "table"
