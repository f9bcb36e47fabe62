"""Incremental scoring: what the search's speed rests on must not change what it finds.

A child table is scored from its parent's `Scored` and the `Change` between them (the columns a step wrote,
the rows it touched), and that score must equal scoring the child afresh, bit for bit, for every kind of
term; the caches under it (a screen of many conditions, a pattern's and a format change's per-value
verdicts) must agree with evaluating each row. A block is searched for the repairs of the term that made
it, and each kind of block has its own learned pruner.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from rlqopt.cleaning import SearchConfig, parse_spec
from rlqopt.cleaning.blocks import partition
from rlqopt.cleaning.expr import And, Cond, Eq, In, Present, Reformable, RegexRewrite, Screen
from rlqopt.cleaning.pruning import LearnedPruner, Pruners
from rlqopt.cleaning.quality import FunctionalDependency, Pattern
from rlqopt.cleaning.search import _BlockSearch, _root, _run, _term, _working_copy
from rlqopt.cleaning.spec import BoundSpec
from rlqopt.cleaning.templates import ActiveDomain, active_domain
from rlqopt.cleaning.transformations import DeleteRows, Transformation


def _table(n: int = 240, seed: int = 0) -> pd.DataFrame:
    """Codes that determine a name, a unit-suffixed amount, a colour codebook and a number, with typos,
    format slips and rare values injected at random."""
    rng = np.random.default_rng(seed)
    names = ["alpha", "bravo", "charlie", "delta", "echo", "foxtrot"]
    code = rng.integers(0, len(names), n)
    df = pd.DataFrame(
        {
            "code": [f"{c:03d}" for c in code],
            "name": [names[c] for c in code],
            "amount": [f"{v} kg" for v in rng.integers(1, 90, n)],
            "colour": rng.choice(["red", "green", "blue"], n),
        }
    ).astype(object)
    df["n"] = rng.normal(50, 5, n).round(1)
    for row in rng.choice(n, n // 8, replace=False):
        col = rng.choice(["code", "name", "amount", "colour", "n"])
        if col == "n":
            df.at[row, col] = 500.0
            continue
        value = str(df.at[row, col])
        df.at[row, col] = {
            "code": value.lstrip("0") or "0",
            "name": value[:-1] + "x",
            "amount": value.replace(" kg", ""),
            "colour": value.upper(),
        }[col]
    df.at[3, "colour"] = ""  # a missing cell
    return df


def _bound(df: pd.DataFrame) -> BoundSpec:
    spec = {
        "constraints": [
            {"fd": "code ⇒ name"},
            {"domain": {"attr": "colour", "values": ["red", "green", "blue"]}},
            {"zscore": {"attr": "n", "threshold": 2.0}},
            {"mad": {"attr": "n"}},
            {"range": {"attr": "n", "min": 30, "max": 70}},
            {"dc": "t1&t2&EQ(t1.name,t2.name)&GT(t1.n,t2.n)&LT(t1.colour,t2.colour)"},
        ],
        "lhs_repair": True,
        "formats": True,
        "value_model": {"min_posterior": 0.5},
        "edit_penalty": 0.1,
        "templates": [{"find_replace": {"attr": "colour"}}],
        "derive_templates": True,
    }
    return parse_spec(spec).bind(df)


def _candidates(df: pd.DataFrame, bound: BoundSpec, domain: ActiveDomain) -> list[Transformation]:
    focus = {c: np.ones(len(df), dtype=bool) for c in df.columns}
    out = list(dict.fromkeys(t for tpl in bound.templates for t in tpl.candidates(df, focus, domain)))
    return [*out, DeleteRows((("colour", "RED"),))]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_rescoring_a_changed_table_equals_scoring_it_afresh(seed: int) -> None:
    df = _working_copy(_table(seed=seed))
    bound = _bound(df)
    kinds = {type(t).__name__ for t in bound.quality.terms()}
    expected = {"FunctionalDependency", "DenialConstraint", "Domain", "NumericRange", "ZScoreOutlier", "MADOutlier"}
    assert expected | {"FormatConformance", "Misplaced", "EditPenalty"} <= kinds
    domain = active_domain(df, sorted({a for t in bound.templates for a in t.attributes()}))
    candidates = _candidates(df, bound, domain)
    assert len(candidates) > 20
    rng = np.random.default_rng(seed)
    changed = 0
    for _ in range(60):
        steps = [candidates[i] for i in rng.choice(len(candidates), int(rng.integers(1, 4)), replace=False)]
        parent = bound.quality.rescore(df)
        after, change = _run(df, steps[:1])
        scored = bound.quality.rescore(after, parent, change)
        assert scored.value == bound.quality.score(after)
        final, more = _run(after, steps[1:])
        if change is not None and more is not None:  # chained: a child's score is the next step's parent
            assert bound.quality.rescore(final, scored, more).value == bound.quality.score(final)
        changed += scored.value != parent.value
    assert changed > 10  # the steps did move the score: the equality was tested where it could fail


def test_a_screen_finds_the_rows_each_condition_holds_on() -> None:
    rng = np.random.default_rng(4)
    df = pd.DataFrame(
        {
            "a": rng.choice(["x", "y", "z", ""], 80),
            "b": rng.choice(["1", "2", "3"], 80),
            "c": rng.choice(["p", "q"], 80),
        },
    ).astype(object)
    conds: tuple[Cond, ...] = (
        And((Eq("a", "x"), Eq("b", "1"), Present("c"))),
        And((Eq("a", "x"), Eq("b", "2"))),  # the same first value, another second
        And((Eq("a", "x"), Eq("b", "1"), Eq("c", "q"))),  # the same first and second values
        Eq("a", "y"),  # one equality alone
        And((Eq("a", ""), Present("a"))),  # never holds: the value is missing
        And((In("b", ("1", "3")), Eq("a", "z"))),  # not screened by an equality
    )
    screen = Screen(conds)
    for frame in (df, df.iloc[:7], df.iloc[[5, 40, 41]]):
        expected = {i: np.flatnonzero(c.evaluate(frame)) for i, c in enumerate(conds)}
        found = screen.hits(frame)
        assert set(found) == {i for i, rows in expected.items() if len(rows)}
        for i, rows in found.items():
            assert rows.tolist() == expected[i].tolist()
        assert screen.any(frame).tolist() == np.any([c.evaluate(frame) for c in conds], axis=0).tolist()


def test_per_value_verdicts_agree_with_judging_each_cell() -> None:
    values = ["12 kg", "7kg", "", None, "x kg", "12 kg", "30 kg", "7kg", "n/a"]
    text = pd.DataFrame({"w": pd.Series(values, dtype=object)})
    arrow = text.astype({"w": "string"})  # not an object column: judged by pandas, as before the caches
    pattern = Pattern("w", r"[0-9]+ kg", ("n/a",))
    assert pattern.codes(text["w"]) is not None and pattern.codes(arrow["w"]) is None
    expected = [False, True, False, False, True, False, False, True, False]
    assert pattern.bad(text).tolist() == pattern.bad(arrow).tolist() == expected
    cond = Reformable("w", r"[0-9]+ kg", RegexRewrite("w", r"([0-9]+) ?kg", r"\1 kg"))
    first, again = cond.evaluate(text), cond.evaluate(text.iloc[::-1])
    reformable = [False, True, False, False, False, False, False, True, False]
    assert first.tolist() == cond._judged(text).tolist() == reformable
    assert again.tolist() == first[::-1].tolist()


def test_a_block_is_searched_for_the_repairs_of_the_term_that_made_it() -> None:
    """An FD block's rows also hold rare values elsewhere (a typo in another column); their repairs belong to
    the blocks of the value model's term, and proposing them in every FD block multiplied its candidates."""
    df = _working_copy(_table(seed=5))
    bound = _bound(df)
    domain = active_domain(df, sorted({a for t in bound.templates for a in t.attributes()}))
    config = SearchConfig(learned_pruning=False)
    fd_blocks = [b for b in partition(df, bound.quality) if b.source == "code ⇒ name"]
    assert fd_blocks
    wider = 0
    for block in fd_blocks:
        view = df.iloc[block.rows]
        quality = bound.quality.restrict(view.index)
        term = _term(quality, block.terms)
        assert isinstance(term, FunctionalDependency)
        focused = _BlockSearch(quality, bound.templates, config, None, lambda: False, domain, term)
        root = focused._focus(_root(view, quality))
        assert set(root) <= {"code", "name"}
        node = _root(view, quality)
        writes = {c for t, _ in focused._candidates(node) for c in t.writes()}
        assert writes <= {"code", "name"}
        everything = _BlockSearch(quality, bound.templates, config, None, lambda: False, domain)
        wider += len(everything._candidates(node)) > len(focused._candidates(node))
    assert wider  # somewhere the other terms' repairs were there to leave out


def test_rows_two_terms_share_are_one_block_that_repairs_both() -> None:
    """FDs with one left-hand side violate on the same groups: the block is made once, and it is searched
    for both rules' repairs (focused on the first alone, hospital with its DCs lost 37 right repairs)."""
    df = pd.DataFrame({"k": ["1"] * 6, "a": ["p"] * 5 + ["q"], "b": ["r"] * 5 + ["s"]}).astype(object)
    bound = parse_spec({"constraints": [{"fd": "k ⇒ a"}, {"fd": "k ⇒ b"}]}).bind(df)
    (block,) = partition(df, bound.quality)
    assert block.terms == (0, 1)
    term = _term(bound.quality, block.terms)
    assert term is not None and set(term.violations(df)) == {"k", "a", "b"}


def test_each_kind_of_block_has_its_own_pruner() -> None:
    pruners = Pruners(LearnedPruner(min_samples=10))
    fd = pruners.of("FunctionalDependency")
    rng = np.random.default_rng(0)
    for _ in range(40):
        x = rng.normal(size=3)
        fd.record(x, bool(x[0] > 0))
    fd.fit()
    assert fd.trained and pruners.of("FunctionalDependency") is fd
    rare = pruners.of("Misplaced")
    assert not rare.trained and rare.keep(rng.normal(size=(50, 3))).all()  # taught nothing by the FD blocks
    snapshot = pruners.snapshot()
    assert snapshot.of("FunctionalDependency").fitted_on == fd.fitted_on
    assert snapshot.of("FunctionalDependency").labels == []
