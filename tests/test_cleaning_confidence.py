"""Soft constraints: the confidence of an FD from its groups, and a false rule down-weighted, not obeyed."""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from rlqopt.bench.error_injection import FD, ErrorMix, inject
from rlqopt.cleaning import SpecError, parse_spec, search
from rlqopt.cleaning.confidence import Support, estimate_support, undecided
from rlqopt.cleaning.profile import tokens
from rlqopt.cleaning.templates import _LEAD
from rlqopt.server.cli import app


def support(groups: list[dict[int, int]]) -> Support:
    """The estimate for groups given as {right-hand value code: rows}."""
    triples = [(g, v, n) for g, counts in enumerate(groups) for v, n in counts.items()]
    key, value, count = (np.array(column) for column in zip(*triples, strict=True))
    return estimate_support(key, value, count)


def test_pure_groups_and_sparse_deviations_hold() -> None:
    assert support([{i: 10} for i in range(50)]).share == pytest.approx(1.0)
    noisy = support([{i: 9, (i + 1) % 50: 1} for i in range(50)])
    assert noisy.share == pytest.approx(1.0) and noisy.error_rate == pytest.approx(0.1)


def test_balanced_splits_do_not_hold() -> None:
    balanced = support([{i % 10: 5, (i + 3) % 10: 5} for i in range(50)])
    assert balanced.share < 0.05 and balanced.majority == 0.0


def test_share_counts_the_groups_that_hold() -> None:
    # 30 groups with one value and 20 balanced splits: the MAP share with one pseudo-group of support, 31/51
    groups = [{i: 10} for i in range(30)] + [{30 + i % 10: 5, 30 + (i + 3) % 10: 5} for i in range(20)]
    assert support(groups).share == pytest.approx(31 / 51, abs=0.01)


def test_independent_values_do_not_hold_even_when_chance_gives_majorities() -> None:
    rng = np.random.default_rng(0)
    # two equally common values in groups of four: chance alone gives a majority in 5/8 of the groups
    groups = [dict(zip(*np.unique(rng.integers(0, 2, 4), return_counts=True), strict=True)) for _ in range(200)]
    estimate = support(groups)
    assert estimate.chance == pytest.approx(0.625, abs=0.02) and estimate.majority > 0.6
    assert estimate.share < 0.5  # below the default drop_below: the rule drives no repairs


def test_a_common_value_with_a_few_broken_pairs_still_holds() -> None:
    # chance gives a majority almost everywhere, so a count beyond chance would call this rule false
    groups = [{0: 14, 1: 1}] * 20 + [{0: 15}] * 60 + [{0: 1, 1: 1}] * 3 + [{1: 2}] * 3
    estimate = support(groups)
    assert estimate.chance > 0.99 and estimate.share > 0.8


def test_groups_of_one_are_no_evidence() -> None:
    estimate = support([{i: 1} for i in range(20)])
    assert estimate.groups == 0 and estimate.share == 1.0


def false_rule_table(rows: int = 600) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(clean, dirty): A ⇒ B holds with 3% injected violations; D is drawn independently of C."""
    rng = np.random.default_rng(7)
    a = rng.integers(0, 30, rows)
    clean = pd.DataFrame(
        {
            "A": [f"a{v}" for v in a],
            "B": [f"b{(v * 7) % 30}" for v in a],
            "C": [f"c{v}" for v in rng.integers(0, 40, rows)],
            "D": [f"d{v}" for v in rng.integers(0, 5, rows)],
        }
    )
    injected = inject(clean, ErrorMix({"fd": 0.03}), fds=[FD("A", "B")], seed=3)
    assert injected.by_type()["fd"] == 18
    return injected.clean, injected.dirty


def test_a_false_rule_is_soft_and_drives_no_repairs() -> None:
    _, dirty = false_rule_table()
    bound = parse_spec({"constraints": [{"fd": "A ⇒ B"}, {"fd": "C ⇒ D"}]}).bind(dirty)
    by_rule = {r.rule: r for r in bound.rules}
    assert by_rule["A ⇒ B"].support.share > 0.9 and not by_rule["A ⇒ B"].soft
    assert by_rule["C ⇒ D"].dropped and by_rule["C ⇒ D"].support.share < 0.5
    assert [t.name for t in bound.constraints.terms()] == ["A ⇒ B"]
    assert [t.attributes() for t in bound.templates] == [("A", "B")]


def test_clean_repairs_the_true_rule_changes_no_cell_of_the_false_one(tmp_path: Path) -> None:
    clean, dirty = false_rule_table()
    data, out, spec = tmp_path / "data.csv", tmp_path / "out.csv", tmp_path / "rules.txt"
    dirty.to_csv(data, index=False)
    spec.write_text("A ⇒ B\nC ⇒ D\n", encoding="utf-8")
    result = CliRunner().invoke(app, ["clean", str(spec), "--csv", str(data), "--out", str(out)])
    assert result.exit_code == 0, result.output
    lines = [line for line in result.output.splitlines() if "treated as soft" in line]
    assert len(lines) == 1 and lines[0].startswith("rule C ⇒ D holds on ")
    assert lines[0].endswith("% of its groups: treated as soft (it drives no repairs)")
    with out.open(newline="", encoding="utf-8") as f:
        cleaned = pd.DataFrame(list(csv.DictReader(f)))
    assert (cleaned["D"] == dirty["D"]).all()
    assert (cleaned["B"] == clean["B"]).all()


def test_obeying_every_rule_keeps_the_false_rule_but_its_groups_are_undecided() -> None:
    """The contrast that makes the test above mean something: with soft rules off, C ⇒ D stays in the quality
    function and derives a repair; each of its groups holds several values about equally, so the repair
    abstains in every one of them (a second line of defence) and D is still unchanged."""
    _, dirty = false_rule_table()
    spec = {"constraints": [{"fd": "A ⇒ B"}, {"fd": "C ⇒ D"}], "confidence": {"soft_below": 0, "drop_below": 0}}
    bound = parse_spec(spec).bind(dirty)
    assert bound.soft_rules == ()
    assert [t.name for t in bound.constraints.terms()] == ["A ⇒ B", "C ⇒ D"]
    (repair,) = [t for t in bound.templates if t.attributes() == ("C", "D")]
    assert repair.truth is not None and len(repair.truth.undecided) == dirty["C"].nunique()
    repaired = search(dirty, bound.quality, bound.templates, bound.config).program.apply(dirty)
    assert (repaired["D"] == dirty["D"]).all()


def test_a_group_with_a_second_population_is_undecided_and_scattered_errors_are_not() -> None:
    # 50 groups of 20 with one stray cell each (ε = 5%); group 0 instead holds 12 against 8
    size = np.full(50, 20)
    top = np.array([12] + [19] * 49)
    runner = np.array([8] + [1] * 49)
    assert undecided(size, top, runner).tolist() == [True] + [False] * 49
    assert not undecided(np.full(50, 20), np.full(50, 19), np.ones(50)).any()
    assert not undecided(np.array([1, 1]), np.array([1, 1]), np.array([0, 0])).any()  # groups of one say nothing


def two_population_table(rows: int = 900) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(clean, dirty): A ⇒ B with 3% scattered violations, and 40% of group a0's rows holding group a1's B
    (a systematic error: its majority is still right, but nothing in the group tells it from a second truth)."""
    rng = np.random.default_rng(11)
    a = rng.integers(0, 30, rows)
    clean = pd.DataFrame({"A": [f"a{v}" for v in a], "B": [f"b{v}" for v in a]})
    dirty = inject(clean, ErrorMix({"fd": 0.03}), fds=[FD("A", "B")], seed=5).dirty
    in_a0 = np.flatnonzero((dirty["A"] == "a0").to_numpy())
    dirty.loc[dirty.index[in_a0[: int(0.4 * len(in_a0))]], "B"] = "b1"
    return clean, dirty


def test_search_abstains_on_an_undecided_group_and_repairs_the_rest() -> None:
    clean, dirty = two_population_table()
    bound = parse_spec({"constraints": [{"fd": "A ⇒ B"}]}).bind(dirty)
    repaired = search(dirty, bound.quality, bound.templates, bound.config).program.apply(dirty)
    changed = repaired["B"] != dirty["B"]
    in_a0 = dirty["A"] == "a0"
    assert not changed[in_a0].any()  # abstained: no value of a0's group is written
    assert (repaired.loc[~in_a0, "B"] == clean.loc[~in_a0, "B"]).mean() > 0.99  # the scattered errors repaired
    assert (repaired.loc[changed, "B"] == clean.loc[changed, "B"]).all()


@pytest.mark.parametrize(
    ("confidence", "where"),
    [
        ({"soft_below": 0.5, "drop_below": 0.8}, "confidence"),
        ({"soft_below": 1.5}, "confidence.soft_below"),
        ({"drop": 0.5}, "confidence.drop"),
    ],
)
def test_confidence_options_are_checked(confidence: dict[str, float], where: str) -> None:
    with pytest.raises(SpecError) as err:
        parse_spec({"constraints": [{"fd": "A ⇒ B"}], "confidence": confidence})
    assert err.value.where == where


def test_a_row_holding_two_other_groups_values_is_left_alone_under_an_fd_and_its_converse() -> None:
    """A ⇔ B (a code and its name): a row (a1, b2) is as likely a wrong a as a wrong b, and neither rule
    says which; it is left alone, while a typo (a value no other group holds) is still repaired."""
    rng = np.random.default_rng(5)
    a = rng.integers(0, 20, 800)
    clean = pd.DataFrame({"A": [f"a{v}" for v in a], "B": [f"name{v}" for v in a]})
    injected = inject(clean, ErrorMix({"fd": 0.03, "typo": 0.02}), fds=[FD("A", "B"), FD("B", "A")], seed=2)
    dirty = injected.dirty
    bound = parse_spec({"constraints": [{"fd": "A ⇒ B"}, {"fd": "B ⇒ A"}]}).bind(dirty)
    ambiguous = {pair for t in bound.templates if t.truth is not None for pair in t.truth.ambiguous}
    assert ambiguous, "the injected violations must include rows holding two other groups' values"
    repaired = search(dirty, bound.quality, bound.templates, bound.config).program.apply(dirty)
    changed = (repaired != dirty).to_numpy()
    assert changed.any()
    assert (repaired.to_numpy()[changed] == clean.to_numpy()[changed]).all()  # every change is right
    pairs = set(zip(dirty["A"], dirty["B"], strict=True))
    for (x,), y in ambiguous & {((x,), y) for x, y in pairs}:
        rows = (dirty["A"] == x) & (dirty["B"] == y)
        assert (repaired[rows] == dirty[rows]).all().all()


def test_the_rest_of_the_row_says_which_cell_of_such_a_row_is_wrong() -> None:
    """The same A ⇔ B with a third column C that each group determines (a region, say, under FDs of its own):
    a row (a1, b2) whose C is a1's group's has the wrong b, one whose C is b2's the wrong a. Most such rows
    are repaired, each in the right cell (two groups share a C one time in seven: those rows stay).
    Measured: 35 of 48 fixed, 35 of 39 changes right."""
    rng = np.random.default_rng(5)
    a = rng.integers(0, 20, 800)
    clean = pd.DataFrame({"A": [f"a{v}" for v in a], "B": [f"name{v}" for v in a], "C": [f"c{v % 7}" for v in a]})
    dirty = inject(clean, ErrorMix({"fd": 0.03}), fds=[FD("A", "B"), FD("B", "A")], seed=2).dirty
    spec = {"constraints": [{"fd": "A ⇒ B"}, {"fd": "B ⇒ A"}, {"fd": "A ⇒ C"}, {"fd": "B ⇒ C"}]}
    bound = parse_spec(spec).bind(dirty)
    repaired = search(dirty, bound.quality, bound.templates, bound.config).program.apply(dirty)
    changed = (repaired != dirty).to_numpy()
    right = (repaired.to_numpy()[changed] == clean.to_numpy()[changed]).mean()
    # Before the rest of the row was asked, none of these rows was repaired and B ⇒ C "repaired" C on them
    # (19 changes, all wrong); a few still are, where C's rule acts on a row whose B is the wrong cell.
    assert right >= 0.85, right  # measured 35 of 39
    cross = ((dirty["A"] != clean["A"]) ^ (dirty["B"] != clean["B"])) & (dirty["C"] == clean["C"])
    fixed = cross & (repaired["A"] == clean["A"]) & (repaired["B"] == clean["B"])
    assert cross.sum() >= 10 and fixed.sum() >= 0.6 * cross.sum(), (int(fixed.sum()), int(cross.sum()))


def _repaired_share(table: pd.DataFrame, clean: pd.DataFrame, spec: dict[str, Any]) -> tuple[float, bool]:
    """The share of the wrong cells repaired, and whether every change is right."""
    bound = parse_spec(spec).bind(table)
    repaired = search(table, bound.quality, bound.templates, bound.config).program.apply(table)
    changed, wrong = (repaired != table).to_numpy(), (table != clean).to_numpy()
    return float((changed & wrong).sum() / wrong.sum()), bool(
        (repaired.to_numpy()[changed] == clean.to_numpy()[changed]).all()
    )


def test_an_identifier_beginning_with_its_group_says_which_cell_is_wrong() -> None:
    """The same A ⇔ B with a phone number per row (unique, so its value votes nothing) that begins with its
    group's dialling code: that leading run is the rest of the row's evidence, and the ambiguous rows are
    repaired in their wrong cells. With the leading runs drawn at random, they are left alone."""
    rng = np.random.default_rng(5)
    a = rng.integers(0, 20, 800)
    tails = [f"{k:03d}-{rng.integers(1000, 9999)}" for k in range(len(a))]
    clean = pd.DataFrame({"A": [f"a{v}" for v in a], "B": [f"name{v}" for v in a]})
    dirty = inject(clean, ErrorMix({"fd": 0.03}), fds=[FD("A", "B"), FD("B", "A")], seed=2).dirty
    spec = {"constraints": [{"fd": "A ⇒ B"}, {"fd": "B ⇒ A"}]}
    coded = pd.Series([f"{v + 10}-{t}" for v, t in zip(a, tails, strict=True)])
    scattered = pd.Series([f"{v}-{t}" for v, t in zip(rng.integers(10, 30, len(a)), tails, strict=True)])
    share, right = _repaired_share(dirty.assign(P=coded), clean.assign(P=coded), spec)
    assert share >= 0.7 and right, share  # measured 0.79
    share, right = _repaired_share(dirty.assign(P=scattered), clean.assign(P=scattered), spec)
    assert share < 0.2 and right, share  # measured 0.00


@settings(max_examples=300, deadline=None)
@given(st.lists(st.text(alphabet="aZ09 -#é\n", max_size=6), min_size=1, max_size=5))
def test_a_values_leading_run_is_its_first_token_when_more_follow(values: list[str]) -> None:
    lead = pd.Series(values, dtype=object).str.extract(_LEAD, expand=False)
    for value, first in zip(values, lead, strict=True):
        runs = tokens(value)
        assert (first if isinstance(first, str) else None) == (runs[0] if len(runs) > 1 else None)
