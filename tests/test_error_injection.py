"""The BART-style error generator: rates, ground truth, and each error type doing what it says."""

from __future__ import annotations

import pandas as pd
import pytest
from hypothesis import given
from hypothesis import strategies as st

from rlqopt.bench.error_injection import ERROR_TYPES, FD, MIXES, ErrorMix, exact_fds, inject, reformat, typo


def _table(rows: int = 400) -> pd.DataFrame:
    """A key, a code that determines a city and a padded zip, a number, a date, a time."""
    codes = [f"c{i % 20:02d}" for i in range(rows)]
    return pd.DataFrame({
        "id": [str(i) for i in range(rows)],
        "code": codes,
        "city": [f"City{int(c[1:]) % 7}" for c in codes],
        "zip": [f"{int(c[1:]) * 37:05d}" for c in codes],
        "weight": [str(40 + i % 50) for i in range(rows)],
        "day": [f"2020-{1 + i % 12:02d}-{1 + i % 28:02d}" for i in range(rows)],
        "at": [f"{i % 24:02d}:{i % 60:02d}" for i in range(rows)],
    })  # fmt: skip


def test_exact_fds_are_the_ones_that_hold_on_groups() -> None:
    fds = {str(fd) for fd in exact_fds(_table())}
    assert {"code ⇒ city", "code ⇒ zip"} <= fds
    assert not any(fd.startswith("id ⇒") for fd in fds)  # a key has no groups to violate
    assert "city ⇒ code" not in fds  # seven cities, twenty codes


def test_ground_truth_lists_exactly_the_changed_cells() -> None:
    t = inject(_table(), MIXES["all"], seed=3)
    changed = {(r, c) for c in t.clean.columns for r in range(len(t.clean)) if t.clean.at[r, c] != t.dirty.at[r, c]}
    assert changed == set(t.errors)
    assert set(t.errors.values()) <= set(ERROR_TYPES)
    assert min(t.by_type()[k] for k in ("fd", "typo", "format", "missing")) > 0


@pytest.mark.parametrize("kind", ["typo", "format", "missing"])
def test_rates_are_shares_of_cells(kind: str) -> None:
    clean = _table()
    t = inject(clean, ErrorMix({kind: 0.05}), fds=[], seed=1)
    share = t.by_type()[kind] / clean.size
    assert 0.035 <= share <= 0.05  # some cells cannot take a format change; none takes two errors


def test_fd_violations_break_only_their_fd() -> None:
    t = inject(_table(), ErrorMix({"fd": 0.05}), fds=[FD("code", "city")], seed=2)
    assert {c for _, c in t.errors} == {"city"}
    broken = t.dirty.groupby("code")["city"].nunique()
    assert (broken > 1).any()
    for row, _ in t.errors:  # each wrong value is a city some other group really has
        assert t.dirty.at[row, "city"] in set(t.clean["city"])


def test_same_seed_same_table_and_another_seed_another() -> None:
    a, b, c = (inject(_table(), MIXES["fd+typo"], seed=s) for s in (5, 5, 6))
    assert a.dirty.equals(b.dirty) and a.errors == b.errors
    assert not a.dirty.equals(c.dirty)


def test_format_changes_keep_the_meaning() -> None:
    import numpy as np

    rng = np.random.default_rng(0)
    assert reformat("00712", rng) == "712"
    assert reformat("2020-03-04", rng) in {"03/04/2020", "04.03.2020", "20200304"}
    assert reformat("14:05", rng) == "2:05 PM"
    assert reformat("64", rng) in {"64.0", *(f"64 {u}" for u in ("kg", "cm", "%", "min", "USD"))}
    assert reformat("--", rng) is None


def test_bad_mixes_and_fds_are_refused() -> None:
    with pytest.raises(ValueError, match="unknown error types"):
        ErrorMix({"smudge": 0.1})
    with pytest.raises(ValueError, match="between 0 and 1"):
        ErrorMix({"typo": 1.5})
    with pytest.raises(ValueError, match="no column 'nope'"):
        inject(_table(), ErrorMix({"fd": 0.1}), fds=[FD("code", "nope")])


@given(st.text(min_size=0, max_size=12), st.integers(0, 2**32 - 1))
def test_a_typo_always_changes_the_value(value: str, seed: int) -> None:
    import numpy as np

    assert typo(value, np.random.default_rng(seed)) != value
