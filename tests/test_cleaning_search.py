"""Search: it repairs FD violations, stops when asked with the best program so far, reports progress,
and the pruning options change how much it evaluates, not what it finds on easy data."""

from __future__ import annotations

import dataclasses

import pandas as pd
import pytest

from rlqopt.cleaning import SearchConfig, SearchProgress, parse_spec, search
from rlqopt.cleaning.blocks import partition
from rlqopt.cleaning.evaluation import repair_scores
from rlqopt.cleaning.pruning import statically_pruned
from rlqopt.cleaning.quality import Pattern, WeightedSum, parse_fd
from rlqopt.cleaning.search import _applied, search_block
from rlqopt.cleaning.spec import BoundSpec
from rlqopt.cleaning.synthetic import DirtyTable, dirty_table
from rlqopt.cleaning.templates import ConditionalAssignTemplate, FindReplaceTemplate, RegexNormaliseTemplate
from rlqopt.cleaning.transformations import ConditionalAssign, FindReplace


@pytest.fixture(scope="module")
def table() -> DirtyTable:
    return dirty_table(entities=18, rows_per_entity=8, attributes=3, error_rate=0.07, seed=3)


def _bound(table: DirtyTable, **search_options: object) -> BoundSpec:
    """FD repairs plus a find-replace template per attribute, whose many poor candidates pruning can skip."""
    spec = {
        "constraints": [{"fd": f} for f in table.fds()],
        "templates": [{"find_replace": {"attr": a}} for a in table.attributes],
        "derive_templates": True,
        "search": search_options,
    }
    return parse_spec(spec).bind(table.dirty)


def test_search_repairs_fd_violations_exactly(table: DirtyTable) -> None:
    bound = _bound(table, learned_pruning=False)
    result = search(table.dirty, bound.quality, bound.templates, bound.config)
    scores = repair_scores(table.dirty, result.program.apply(table.dirty), table.clean)["all"]
    assert scores.errors > 20
    assert scores.precision == 1.0 and scores.recall == 1.0
    assert result.score_after > result.score_before
    assert all(isinstance(s, ConditionalAssign | FindReplace) for s in result.program)


def test_learned_pruning_evaluates_less_and_finds_the_same(table: DirtyTable) -> None:
    plain = _bound(table, learned_pruning=False)
    learned = _bound(table, learned_pruning=True)
    a = search(table.dirty, plain.quality, plain.templates, plain.config)
    b = search(table.dirty, learned.quality, learned.templates, learned.config)
    assert sum(r.learned_pruned for r in b.blocks) > 0
    assert b.evaluations < a.evaluations
    assert b.score_after == pytest.approx(a.score_after)


def test_search_is_anytime(table: DirtyTable) -> None:
    bound = _bound(table, learned_pruning=False)
    seen: list[SearchProgress] = []
    calls = {"n": 0}

    def stop() -> bool:
        calls["n"] += 1
        return calls["n"] > 40

    result = search(
        table.dirty, bound.quality, bound.templates, bound.config, on_progress=seen.append, should_stop=stop
    )
    assert result.stopped
    assert 0 < len(result.program) < 40
    assert result.score_after > result.score_before
    assert seen and seen[-1].program_length == len(result.program)
    full = search(table.dirty, bound.quality, bound.templates, bound.config)
    assert full.score_after > result.score_after


def test_blocks_follow_violations_or_a_partition_attribute(table: DirtyTable) -> None:
    bound = _bound(table)
    blocks = partition(table.dirty, bound.quality)
    assert blocks and all(len(b.rows) == 8 for b in blocks)  # one entity's rows per violating FD group
    by_key = partition(table.dirty, bound.quality, by="k")
    assert {len(b.rows) for b in by_key} == {8}
    assert len(by_key) <= len(blocks)


def test_strategies_agree_on_a_small_block() -> None:
    df = pd.DataFrame({"k": ["a"] * 5, "v": ["p", "p", "p", "q", "r"], "w": ["s", "s", "t", "s", "s"]}).astype(object)
    quality = WeightedSum(((1.0, parse_fd("k ⇒ v")), (1.0, parse_fd("k ⇒ w"))))
    templates = [ConditionalAssignTemplate("v", ("k",)), FindReplaceTemplate("w"), FindReplaceTemplate("v")]
    results = {}
    for strategy in ("best_first", "bfs", "dfs"):
        config = SearchConfig(k=2, strategy=strategy, learned_pruning=False)  # type: ignore[arg-type]
        program, score, counters = search_block(df, quality, templates, config)
        results[strategy] = (score, counters.evaluated)
        assert program.apply(df)["v"].nunique() == 1 and program.apply(df)["w"].nunique() == 1
    assert results["bfs"][0] == results["dfs"][0] == results["best_first"][0] == 1.0
    assert results["best_first"][1] < results["bfs"][1] == results["dfs"][1]


def test_dynamic_pruning_only_proposes_fixes_for_violating_cells() -> None:
    df = pd.DataFrame({"s": ["12 pts", "7 pts", "3x pts"], "t": ["a", "b", "c"]}).astype(object)
    quality = Pattern("s", r"\d+ pts")
    templates = [RegexNormaliseTemplate("s", r"(\d+)x pts", r"\1 pts"), FindReplaceTemplate("t")]
    on = search_block(df, quality, templates, SearchConfig(k=1, learned_pruning=False))
    off = search_block(
        df, quality, templates, dataclasses.replace(SearchConfig(k=1, learned_pruning=False), dynamic_pruning=False)
    )
    assert on[2].candidates == 1 and off[2].candidates > 1
    assert str(on[0]) == str(off[0]) == "  1. regex_normalise(s: /(\\d+)x pts/ -> '\\\\1 pts')"


def test_static_rules() -> None:
    a = FindReplace("c", "x", "y")
    assert statically_pruned([a], a) == "no_repeat"
    assert statically_pruned([a], FindReplace("c", "y", "x")) == "no_undo"
    assign = ConditionalAssign((("k", 1),), "c", "v")
    assert statically_pruned([assign], ConditionalAssign((("k", 1),), "c", "w")) == "no_overwrite"
    assert statically_pruned([], FindReplace("c", "x", "x")) == "no_noop"
    assert statically_pruned([a], FindReplace("c", "z", "y")) is None


def test_a_block_program_that_lowers_the_tables_quality_is_not_applied() -> None:
    """A block's steps are judged on the block; an assignment keyed by a group's value rewrites the group's
    rows outside it as well. Applied to the whole table, the steps are kept only where the table's quality
    (violations and the edit penalty) does not fall."""
    df = pd.DataFrame({"key": ["1"] * 13 + ["2"] * 3, "name": ["ar"] * 12 + ["mz"] * 4}).astype(object)
    quality = parse_spec({"constraints": [{"fd": "key ⇒ name"}], "edit_penalty": 0.1}).bind(df).quality
    before = quality.rescore(df)
    wrong = (ConditionalAssign((("key", "1"),), "name", "mz"),)  # on a block of row 12 alone it changes nothing
    table, steps, score = _applied(df, wrong, quality, before)
    assert table is df and steps == () and score == before
    right = (ConditionalAssign((("key", "1"),), "name", "ar"),)
    table, steps, score = _applied(df, right, quality, before)
    assert steps == right and score.value > before.value and (table["name"][:13] == "ar").all()
    assert score.value == quality.score(table)
