"""Search for a short cleaning program that maximises quality: greedy best-first, block by block.

Per block, the frontier holds materialised programs (the block as each
program leaves it), so extending a program costs one transformation plus one
re-score. Candidates come from the templates, restricted by dynamic pruning to
cells that currently violate the quality function, filtered by the static
rules and, once it has data, by the learned pruner that is shared across
blocks. Each block's program is applied to the whole table and appended to
the result, and the table is re-partitioned for another round while rounds
still find repairs (a repair can expose violations a dirty key had hidden).

The search is anytime: `should_stop` is polled between evaluations and the
best program found so far is returned; `on_progress` hears about every block.
BFS and DFS (exhaustive up to length k, with the same pruning) exist as
baselines for the benchmarks.
"""

from __future__ import annotations

import contextlib
import hashlib
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import pandas as pd

from rlqopt.cleaning.blocks import Block, partition
from rlqopt.cleaning.program import Program
from rlqopt.cleaning.pruning import LearnedPruner, featurise, statically_pruned
from rlqopt.cleaning.quality.base import CellMask, QualityFunction
from rlqopt.cleaning.templates import ActiveDomain, Template, active_domain
from rlqopt.cleaning.transformations import Transformation

Strategy = Literal["best_first", "bfs", "dfs"]
_EPS = 1e-12


@dataclass(frozen=True)
class SearchConfig:
    k: int = 3
    gamma: float = 1.0
    max_frontier: int = 4
    patience: int = 1
    strategy: Strategy = "best_first"
    static_pruning: bool = True
    dynamic_pruning: bool = True
    learned_pruning: bool = True
    prune_threshold: float = 0.1
    explore: float = 0.05
    block_by: str | None = None
    rounds: int = 4
    max_evals_per_block: int = 20000
    seed: int = 0

    def __post_init__(self) -> None:
        if self.k < 1:
            raise ValueError(f"k must be >= 1, got {self.k}")
        if not 0 < self.gamma <= 1:
            raise ValueError(f"gamma must be in (0, 1], got {self.gamma}")
        for name in ("max_frontier", "rounds", "max_evals_per_block"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.patience < 0:
            raise ValueError(f"patience must be >= 0, got {self.patience}")
        for name in ("prune_threshold", "explore"):
            if not 0 <= getattr(self, name) <= 1:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")


@dataclass(frozen=True)
class BlockReport:
    index: int
    round: int
    source: str
    rows: int
    candidates: int
    evaluated: int
    static_pruned: int
    learned_pruned: int
    seconds: float  # searching the block and refitting the pruner; applying its program to the table is not in it
    score_before: float
    score_after: float
    steps: int


@dataclass(frozen=True)
class SearchProgress:
    round: int
    block: int
    blocks_in_round: int
    program_length: int
    score: float


@dataclass
class SearchResult:
    program: Program
    score_before: float
    score_after: float
    blocks: list[BlockReport] = field(default_factory=list)
    stopped: bool = False
    seconds: float = 0.0
    workers: int = 1  # the workers that searched: 1 below the size threshold, without Ray, or kept in-process
    workers_from: int | None = None  # the block from which a parallel search's workers searched (None: never)

    @property
    def evaluations(self) -> int:
        return sum(b.evaluated for b in self.blocks)


@dataclass
class _Node:
    steps: tuple[Transformation, ...]
    df: pd.DataFrame
    score: float


@dataclass
class _Counters:
    candidates: int = 0
    evaluated: int = 0
    static: int = 0
    learned: int = 0


class _Stop(Exception):
    """Raised inside a block when the caller asked to stop or the evaluation budget ran out."""


@dataclass
class _BlockSearch:
    quality: QualityFunction
    templates: Sequence[Template]
    config: SearchConfig
    pruner: LearnedPruner | None
    should_stop: Callable[[], bool]
    domain: ActiveDomain | None = None
    counters: _Counters = field(default_factory=_Counters)
    best: _Node | None = None
    stopped: bool = False

    def _focus(self, df: pd.DataFrame) -> CellMask:
        if self.config.dynamic_pruning:
            return self.quality.violations(df)
        return {c: np.ones(len(df), dtype=bool) for c in df.columns}

    def _candidates(self, node: _Node) -> list[tuple[Transformation, np.ndarray | None]]:
        """The candidates to evaluate at `node`, each with its learned-pruning features (None when off)."""
        focus = self._focus(node.df)
        proposed = list(dict.fromkeys(t for tpl in self.templates for t in tpl.candidates(node.df, focus, self.domain)))
        self.counters.candidates += len(proposed)
        if self.config.static_pruning:
            kept = [t for t in proposed if statically_pruned(node.steps, t) is None]
            self.counters.static += len(proposed) - len(kept)
            proposed = kept
        if self.pruner is not None and proposed:
            x = featurise(node.df, proposed, focus, len(node.steps))
            keep = self.pruner.keep(x)
            self.counters.learned += int((~keep).sum())
            return [(t, x[i]) for i, t in enumerate(proposed) if keep[i]]
        return [(t, None) for t in proposed]

    def _evaluate(self, node: _Node, t: Transformation, features: np.ndarray | None) -> _Node:
        if self.should_stop() or self.counters.evaluated >= self.config.max_evals_per_block:
            self.stopped = self.should_stop()
            raise _Stop
        df = t.apply(node.df)
        child = _Node((*node.steps, t), df, self.quality.score(df))
        self.counters.evaluated += 1
        if self.pruner is not None and features is not None:
            self.pruner.record(features, child.score > node.score + _EPS)
        if self.best is None or child.score > self.best.score + _EPS:
            self.best = child
        return child

    def _expand(self, node: _Node) -> list[_Node]:
        return [self._evaluate(node, t, x) for t, x in self._candidates(node)]

    def run(self, root: _Node) -> _Node:
        self.best = root
        with contextlib.suppress(_Stop):
            {"best_first": self._best_first, "bfs": self._bfs, "dfs": self._dfs}[self.config.strategy](root)
        return self.best

    def _best_first(self, root: _Node) -> None:
        """Greedy best-first with plateau lookahead: a level that does not beat the best program so far is
        still expanded `patience` more times, because two repairs that only help together (fix a key, then
        the value it now disagrees with) score no better than nothing after the first of them."""
        frontier, best, stale = [root], root.score, 0
        for _ in range(self.config.k):
            children = [c for node in frontier for c in self._expand(node)]
            if not children:
                return
            top = max(c.score for c in children)
            if top > best + _EPS:
                best, stale = top, 0
            else:
                stale += 1
                if stale > self.config.patience:
                    return
            kept = [c for c in children if c.score >= self.config.gamma * top]
            kept.sort(key=lambda c: -c.score)
            frontier = kept[: self.config.max_frontier]

    def _bfs(self, root: _Node) -> None:
        level = [root]
        for _ in range(self.config.k):
            level = [c for node in level for c in self._expand(node)]
            if not level:
                return

    def _dfs(self, root: _Node) -> None:
        if len(root.steps) >= self.config.k:
            return
        for t, x in self._candidates(root):
            self._dfs(self._evaluate(root, t, x))


def _report(
    index: int, round_no: int, block: Block, c: _Counters, seconds: float, before: float, after: float, steps: int
) -> BlockReport:
    """What one searched block did: the serial and the parallel search report it alike."""
    return BlockReport(
        index, round_no, block.source, len(block.rows), c.candidates, c.evaluated, c.static, c.learned, seconds,
        before, after, steps,
    )  # fmt: skip


def _applied(
    current: pd.DataFrame, steps: Sequence[Transformation], quality: QualityFunction, table_score: float
) -> tuple[pd.DataFrame, tuple[Transformation, ...], float]:
    """The table with a block's steps, the steps and the table's score; or the table as it was, no steps and
    its score, where the steps lower the table's quality. A block's program is judged on the block, but a
    step keyed by a group's value (``if key = 1: name := ...``) rewrites that group's rows outside the block
    too, and a block holding mostly the group's wrong rows can make the wrong value look right."""
    if not steps:
        return current, (), table_score
    after = current
    for step in steps:
        after = step.apply(after)
    score = quality.score(after)
    return (after, tuple(steps), score) if score >= table_score else (current, (), table_score)


def _working_copy(df: pd.DataFrame) -> pd.DataFrame:
    """The table with text held as plain Python objects: the same values, but small blocks of it factorise
    and copy several times faster than Arrow-backed strings, and search does that for every candidate."""
    text = [c for c in df.columns if pd.api.types.is_string_dtype(df[c].dtype) and df[c].dtype != object]
    return df.astype(dict.fromkeys(text, object)) if text else df


def _signature(df: pd.DataFrame) -> str:
    return hashlib.sha1(pd.util.hash_pandas_object(df, index=True).to_numpy().tobytes()).hexdigest()


def _start(
    df: pd.DataFrame, quality: QualityFunction, templates: Sequence[Template], config: SearchConfig
) -> tuple[float, LearnedPruner | None, pd.DataFrame, SearchResult, ActiveDomain]:
    """What the serial and the parallel search both begin from (the same start is half of the same program):
    the clock, the pruner, a working copy, the empty result and the active domain."""
    if not df.index.is_unique:
        raise ValueError("search needs a DataFrame with a unique index (blocks and the edit penalty align rows by it)")
    started = time.perf_counter()
    pruner = LearnedPruner(config.prune_threshold, config.explore, seed=config.seed) if config.learned_pruning else None
    domain = active_domain(df, sorted({a for t in templates for a in t.attributes()}))
    result = SearchResult(Program(), quality.score(df), 0.0)
    return started, pruner, _working_copy(df), result, domain


def search(
    df: pd.DataFrame,
    quality: QualityFunction,
    templates: Sequence[Template],
    config: SearchConfig | None = None,
    *,
    on_progress: Callable[[SearchProgress], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
) -> SearchResult:
    """Find a program of block programs (each at most `config.k` long) that raises `quality` on `df`."""
    config = config or SearchConfig()
    stop = should_stop or (lambda: False)
    started, pruner, current, result, domain = _start(df, quality, templates, config)
    program = result.program
    table_score = result.score_before
    searched: set[str] = set()
    for round_no in range(config.rounds):
        blocks = partition(current, quality, config.block_by)
        changed = False
        for i, block in enumerate(blocks):
            view = current.iloc[block.rows]
            sig = _signature(view)
            if sig in searched:
                continue
            searched.add(sig)
            block_quality = quality.restrict(view.index)
            if pruner is not None:
                pruner.reseed(sig)
            runner = _BlockSearch(block_quality, templates, config, pruner, stop, domain)
            t0 = time.perf_counter()
            root = _Node((), view, block_quality.score(view))
            best = runner.run(root)
            if pruner is not None:
                pruner.fit()
            seconds = time.perf_counter() - t0  # the block's own work: what a parallel worker would take over
            current, steps, table_score = _applied(current, best.steps, quality, table_score)
            program = Program(program.steps + steps)
            changed |= bool(steps)
            c, index = runner.counters, len(result.blocks)
            result.blocks.append(_report(index, round_no, block, c, seconds, root.score, best.score, len(steps)))
            if on_progress is not None:
                on_progress(SearchProgress(round_no, i + 1, len(blocks), len(program), best.score))
            if runner.stopped or stop():
                result.stopped = True
                break
        if result.stopped or not changed:
            break
    result.program = program
    result.score_after = quality.score(current)
    result.seconds = time.perf_counter() - started
    return result


def search_block(
    df: pd.DataFrame,
    quality: QualityFunction,
    templates: Sequence[Template],
    config: SearchConfig,
    pruner: LearnedPruner | None = None,
    domain: ActiveDomain | None = None,
) -> tuple[Program, float, _Counters]:
    """Search one block as it stands (no partitioning): the unit the strategy benchmarks time."""
    runner = _BlockSearch(quality, templates, config, pruner, lambda: False, domain)
    best = runner.run(_Node((), df, quality.score(df)))
    return Program(best.steps), best.score, runner.counters
