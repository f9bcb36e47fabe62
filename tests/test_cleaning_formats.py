"""Learned formats: the profiler on constructed columns, the format changes it yields restoring injected
format errors (and touching nothing else), and their SQL leaving the pandas executor's table."""

from __future__ import annotations

import re
import uuid
from collections.abc import Callable
from typing import Any

import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rlqopt.bench.error_injection import ErrorMix, inject
from rlqopt.cleaning import Program, compile_sql, parse_spec, search
from rlqopt.cleaning.errors import SpecError
from rlqopt.cleaning.formats import format_changes
from rlqopt.cleaning.profile import profile_column, tokens
from rlqopt.cleaning.quality.formats import FormatConformance
from rlqopt.cleaning.transformations import Reformat
from rlqopt.connectors.duckdb import DuckDBConnector
from rlqopt.connectors.postgres import PostgresConnector
from tests.test_cleaning_equivalence import duck_module, rows, run_sql  # noqa: F401  (duck_module: a fixture)

SEARCH = {"k": 3, "rounds": 2, "learned_pruning": False, "seed": 0}


def _codes(rng: np.random.Generator, n: int) -> list[str]:
    return [f"{int(v):05d}" for v in rng.integers(0, 30000, n)]


def _dates(rng: np.random.Generator, n: int) -> list[str]:
    days = pd.Timestamp("2001-01-01") + pd.to_timedelta(rng.integers(0, 7000, n), unit="D")
    return [d.strftime("%Y-%m-%d") for d in days]


def _times(rng: np.random.Generator, n: int) -> list[str]:
    return [f"{int(h):02d}:{int(m):02d}" for h, m in zip(rng.integers(0, 24, n), rng.integers(0, 60, n), strict=True)]


def _counts(rng: np.random.Generator, n: int) -> list[str]:
    return [str(int(v)) for v in rng.integers(1, 500, n)]


def _words(rng: np.random.Generator, n: int) -> list[str]:
    return [str(w) for w in rng.choice(["red", "green", "blue", "dark grey", "white"], n)]


def _present(values: list[str], rng: np.random.Generator) -> list[str]:
    """The column with a share of missing cells, which neither the profile nor the repairs may use."""
    return ["" if rng.random() < 0.05 else v for v in values]


@pytest.mark.parametrize("make", [_codes, _dates, _times, _counts, _words], ids=lambda f: f.__name__[1:])
def test_learned_format_restores_injected_format_errors_and_nothing_else(
    make: Callable[[np.random.Generator, int], list[str]],
) -> None:
    rng = np.random.default_rng(7)
    clean = pd.DataFrame({"v": _present(make(rng, 400), rng)})
    injected = inject(clean, ErrorMix({"format": 0.05}), fds=[], seed=3)
    wrong = injected.dirty["v"] != injected.clean["v"]
    assert wrong.sum() >= 8, "the generator must have something to restore"
    bound = parse_spec({"formats": True, "search": SEARCH}).bind(injected.dirty)
    result = search(injected.dirty, bound.quality, bound.templates, bound.config)
    repaired = result.program.apply(injected.dirty)
    assert all(isinstance(step, Reformat) for step in result.program)
    changed = repaired["v"] != injected.dirty["v"]
    assert not (changed & ~wrong).any(), "a conforming or missing cell was touched"
    assert repaired["v"].tolist() == injected.clean["v"].tolist(), result.program


def test_unit_suffix_normalised_but_a_wrong_number_kept() -> None:
    """'95x' is the unit written wrong; '9x%' has the column's unit, so its number is wrong: no format fix."""
    values = [f"{v}%" for v in range(1, 100)] * 3 + ["empty"] * 30 + ["95x", "61 pct", "9x%", "7"]
    df = pd.DataFrame({"score": values})
    profile = profile_column(df["score"])
    assert profile is not None and profile.conform == r"(?:[0-9]+%)|(?:empty)"
    program = Program(format_changes("score", df["score"], profile))
    out = program.apply(df)["score"].tolist()
    assert out[-4:] == ["95%", "61%", "9x%", "7%"]
    assert out[:-4] == values[:-4]


def test_number_text_normalised_to_the_columns_decimals() -> None:
    ints = pd.DataFrame({"n": [str(v) for v in range(100)] + ["12.0", "7.00", "3.5"]})
    profile = profile_column(ints["n"])
    assert profile is not None
    out = Program(format_changes("n", ints["n"], profile)).apply(ints)["n"].tolist()
    assert out[-3:] == ["12", "7", "3.5"]  # 3.5 is not an integer written another way
    decimals = pd.DataFrame({"x": [f"{v / 4:.2f}" for v in range(100)] + ["12", "3.5"]})
    profile = profile_column(decimals["x"])
    assert profile is not None
    out = Program(format_changes("x", decimals["x"], profile)).apply(decimals)["x"].tolist()
    assert out[-2:] == ["12.00", "3.5"]


def test_profile_of_constructed_columns() -> None:
    codes = pd.Series(["00123", "04567", "12345", "99999"] * 10 + [None, ""])
    profile = profile_column(codes)
    assert profile is not None and profile.conform == "(?:[0-9]{5})" and profile.pad_width == 5
    zips = profile_column(pd.Series(["35233", "36049", "12345"] * 10))
    assert zips is not None and not zips.pad_width  # fixed width, but nothing shows padding zeros
    rng = np.random.default_rng(1)
    words = ["alpha", "beta", "gamma", "delta", "(see", "note)", "no.", "4b"]
    free = [" ".join(rng.choice(words, int(rng.integers(1, 12)))) for _ in range(200)]
    text = profile_column(pd.Series(free))
    assert text is not None and text.forms == () and text.case == "lower" and text.trimmed
    assert profile_column(pd.Series([None, "", None])) is None


def test_outer_spaces_are_content_where_spaces_fall_anywhere() -> None:
    """Random characters with spaces among them start or end with one as often as any position holds one:
    no trim is learned. Words (inner spaces, next to no outer ones) and codes (no inner ones) get one."""
    rng = np.random.default_rng(3)
    alphabet = list("abcdefghijklmnopqrstuvwxyz0123456789,. ")
    noise = pd.Series(["".join(rng.choice(alphabet, int(rng.integers(10, 40)))) for _ in range(1000)])
    assert (noise.str.strip() != noise).mean() > 0.02  # content that does start or end with a space
    profile = profile_column(noise)
    assert profile is None or not profile.trimmed
    words = pd.Series([" ".join(rng.choice(["red", "dark", "grey"], 3)) for _ in range(500)] + [" red", "grey "])
    codes = pd.Series([f"k{int(v)}" for v in rng.integers(0, 900, 500)] + [" k12", "k7 "])
    for column in (words, codes):
        learned = profile_column(column)
        assert learned is not None and learned.trimmed


def test_case_change_rewrites_only_values_written_wholly_in_the_other_case() -> None:
    text = pd.Series([f"the {w} fox" for w in ["quick", "brown", "lazy", "red", "old"] * 30])
    profile = profile_column(text)
    assert profile is not None and profile.case == "lower"
    df = pd.DataFrame({"v": ["THE RED FOX", "the Red fox", "the red fox"]})
    out = Program(format_changes("v", text, profile)).apply(df)["v"].tolist()
    assert out == ["the red fox", "the Red fox", "the red fox"]  # a capital inside lower-case text is content


def test_literal_words_in_another_case_are_written_as_the_form_writes_them() -> None:
    names = pd.Series([f"Supplier#{i:06d}" for i in range(80)])
    profile = profile_column(names)
    assert profile is not None
    df = pd.DataFrame({"v": ["SUPPLIER#000012", "supplier#000013", "Supplier#00001", "SUPPLIER#12", "Supplier#000014"]})
    out = Program(format_changes("v", names, profile)).apply(df)["v"].tolist()
    # only the words change case; a value the rewrite leaves outside the format is left as it is
    assert out == ["Supplier#000012", "Supplier#000013", "Supplier#00001", "SUPPLIER#12", "Supplier#000014"]


def test_padding_uses_the_code_forms_width_when_another_form_is_more_common() -> None:
    values = pd.Series([f"AB-{i}" for i in range(60)] + [f"{i:05d}" for i in range(1, 41)])
    profile = profile_column(values)
    assert profile is not None and profile.pad_width == 5
    pads = [c for c in format_changes("v", values, profile) if c.change == "pad"]
    assert [c.width for c in pads] == [5]


def test_missing_cells_do_not_shape_the_profile() -> None:
    values = ["ab-1", "cd-22", "ef-3"] * 20
    assert profile_column(pd.Series(values)) == profile_column(pd.Series(values + [""] * 200 + [None] * 200))


@given(st.lists(st.text(alphabet="aZ0 -.%_é", min_size=1, max_size=8), min_size=1, max_size=30))
def test_tokens_join_back_to_the_value(values: list[str]) -> None:
    for v in values:
        assert "".join(tokens(v)) == v


@given(
    width=st.integers(2, 7),
    numbers=st.lists(st.integers(0, 10**7 - 1), min_size=20, max_size=60),
    suffix=st.sampled_from(["", "%", " kg", " patients"]),
)
def test_every_value_written_in_the_one_form_conforms(width: int, numbers: list[int], suffix: str) -> None:
    values = pd.Series([f"{n % 10**width:0{width}d}{suffix}" for n in numbers])
    profile = profile_column(values)
    assert profile is not None and profile.conform is not None
    assert all(re.fullmatch(profile.conform, v) for v in values)
    assert not re.fullmatch(profile.conform, f"{values[0]}x")


def test_conformance_counts_over_present_cells_on_both_engines(pg: PostgresConnector) -> None:
    df = pd.DataFrame({"rid": range(8), "v": ["00123", "123", "04567", None, "", "12345", "1x345", "55555"]})
    quality = FormatConformance("v", "[0-9]{5}")
    assert quality.count(df) == 2 and quality.score(df) == pytest.approx(1 - 2 / 6)
    duck = DuckDBConnector(":memory:")
    for conn in (duck, pg):
        table = f"fmt_{uuid.uuid4().hex[:8]}"
        conn.load_df(table, df)
        try:
            assert quality.count_in(conn, table) == 2
            assert quality.measure(conn, table) == pytest.approx(quality.score(df))
        finally:
            conn.execute(f'DROP TABLE "{table}"')
    duck.close()


def test_formats_spec_errors() -> None:
    df = pd.DataFrame({"a": ["x"] * 3, "n": [1, 2, 3]})
    with pytest.raises(SpecError, match=r"formats\.min_share"):
        parse_spec({"formats": {"min_share": 0}})
    with pytest.raises(SpecError, match=r"formats\.colour"):
        parse_spec({"formats": {"colour": 1}})
    with pytest.raises(SpecError, match="learned format needs a text column"):
        parse_spec({"formats": {"attrs": ["n"]}}).bind(df)


# -- compiled SQL equals the in-memory executor ---------------------------------------------------------

POOL = [
    "00123", "123", "12345", "1234567", "12.0", "7.00", "3.5", "12 kg", "95x", "9x%", "95%", "empty",
    "2020-01-31", "01/31/2020", "31.01.2020", "20200131", "13/45/2020", "2020/01/31", "09:05", "9:05 PM",
    "12:30 am", "13:61", "Yes", " yes", "yes ", "YES", "no", "ÉCOLE", "a  b", "x", "-4.0", "CUSTOMER#017",
    "customer#1234", "Customer#017",
]  # fmt: skip


def _changes() -> list[Reformat]:
    """Every kind of change, each learned from a column written in the form it repairs towards."""
    columns = {
        "code": ["00123", "04567", "12345"] * 10,
        "score": ["95%", "40%", "empty"] * 10,
        "int": ["1", "22", "-4"] * 10,
        "dec": ["1.00", "2.50", "3.25"] * 10,
        "date": ["2020-01-31", "1999-12-01", "2011-07-04"] * 10,
        "us": ["01/31/2020", "12/01/1999", "07/04/2011"] * 10,
        "time": ["09:05", "23:59", "00:00"] * 10,
        "word": ["yes", "no", "dark grey"] * 10,
        "upper": ["YES", "NO", "N/A"] * 10,
        "name": ["Customer#001", "Customer#017", "Customer#123"] * 10,
    }
    out: list[Reformat] = []
    for values in columns.values():
        series = pd.Series(values)
        profile = profile_column(series)
        assert profile is not None
        out.extend(format_changes("a", series, profile))
    kinds = {c.change for c in out}
    assert kinds == {"unit", "number", "date", "trim", "case", "pad", "lower", "upper", "clock"}, kinds
    return out


CHANGES = _changes()


@st.composite
def _cases(draw: st.DrawFn) -> tuple[pd.DataFrame, Program]:
    n = draw(st.integers(3, 12))
    cell = st.one_of(st.none(), st.just(""), st.sampled_from(POOL))
    df = pd.DataFrame(
        {
            "id": list(range(1, n + 1)),
            "a": draw(st.lists(cell, min_size=n, max_size=n)),
            "b": draw(st.lists(cell, min_size=n, max_size=n)),
        }
    ).astype({"a": object, "b": object})
    return df, Program(tuple(draw(st.lists(st.sampled_from(CHANGES), min_size=1, max_size=6))))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(case=_cases())
def test_format_changes_sql_equals_pandas(
    case: tuple[pd.DataFrame, Program],
    duck_module: Any,  # noqa: F811  (the imported fixture)
    pg: PostgresConnector,
) -> None:
    df, program = case
    expected = rows(program.apply(df))
    for conn in (duck_module, pg):
        table = f"fmt_{uuid.uuid4().hex[:8]}"
        got = run_sql(conn, df, compile_sql(program, conn.dialect, table=table), table)
        assert rows(got) == expected, f"{conn.dialect} differs for\n{program}"


def test_every_change_kind_changes_some_pool_value() -> None:
    """Guards the equivalence test: each change really rewrites a value of the pool."""
    df = pd.DataFrame({"a": POOL})
    for kind in {c.change for c in CHANGES}:
        assert any(c.touched_rows(df).any() for c in CHANGES if c.change == kind), kind
