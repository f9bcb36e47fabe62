"""Search for a short cleaning program that maximises quality: greedy best-first, block by block.

Per block, the frontier holds materialised programs (the block as each
program leaves it), so extending a program costs one transformation plus one
re-score (incremental: `QualityFunction.rescore`). Candidates come from the
templates, restricted by dynamic pruning to the cells that violate the terms
that made the block (and those the block's own steps made violate), filtered
by the static rules and, once it has data, by the learned pruner of the
block's kind (`Pruners`). Each block's program is applied to the whole table and appended to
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
from rlqopt.cleaning.pruning import LearnedPruner, Pruners, featurise, statically_pruned
from rlqopt.cleaning.quality.base import CellMask, Change, QualityFunction, Scored, union
from rlqopt.cleaning.quality.combine import WeightedSum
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
    scored: Scored

    @property
    def score(self) -> float:
        return self.scored.value


def _run(df: pd.DataFrame, steps: Sequence[Transformation]) -> tuple[pd.DataFrame, Change | None]:
    """`df` after `steps`, and where it changed (None where a step deleted rows: every term is scored again)."""
    rows: np.ndarray | None = np.zeros(len(df), dtype=bool)
    for step in steps:
        df, touched = step.applied(df)
        rows = None if rows is None or touched is None else rows | touched
    written = _written(steps)
    return df, None if rows is None or written is None else Change(written, rows)


def _written(steps: Sequence[Transformation]) -> frozenset[str] | None:
    """The columns `steps` write, or None where one of them may delete rows (then any term may change)."""
    if not all(t.rule() for t in steps):
        return None
    return frozenset(c for t in steps for c in t.writes())


def _root(df: pd.DataFrame, quality: QualityFunction) -> _Node:
    return _Node((), df, quality.rescore(df))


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
    focus_on: QualityFunction | None = None  # the term whose violations made the block (None: all of `quality`)
    counters: _Counters = field(default_factory=_Counters)
    best: _Node | None = None
    stopped: bool = False
    _given: _Node | None = None  # the block as given (the root)
    _at_root: dict[int, CellMask] = field(default_factory=dict)  # per term, its violations in the block as given

    def _focus(self, node: _Node) -> CellMask:
        """The cells candidates must touch: those violating the terms that made the block, and those that the
        block's own steps made violate. The block's rows also break other terms (a learned format, a rare
        value), and each of those cells is in a block of its own term; proposing their repairs here too
        multiplied a large FD block's candidates (adult, 10,000 rows: most of 600 evaluations in a 440-row
        block were other columns' repairs). A cell a step reveals is this block's to repair: a row whose
        wrong key is fixed joins a group whose value it disagrees with, and only the next step here can
        make the pair pay (hospital with its DCs: 37 such repairs)."""
        df = node.df
        if not self.config.dynamic_pruning:
            return {c: np.ones(len(df), dtype=bool) for c in df.columns}
        if self.focus_on is None:
            return self.quality.violations(df)
        own = self.focus_on.violations(df)
        if not node.steps or self._given is None:
            return own
        written = _written(node.steps)
        rows = self._given.df.index.get_indexer(df.index)  # a step may have deleted rows; none are added
        revealed = []
        for i, term in enumerate(self.quality.terms()):
            if written is not None and written.isdisjoint(term.attributes()):
                continue  # a term that reads no written column reveals nothing
            if i not in self._at_root:
                self._at_root[i] = term.violations(self._given.df)
            before = self._at_root[i]
            revealed.append({c: m & ~before[c][rows] if c in before else m for c, m in term.violations(df).items()})
        return union([own, *revealed])

    def _candidates(self, node: _Node) -> list[tuple[Transformation, np.ndarray | None]]:
        """The candidates to evaluate at `node`, each with its learned-pruning features (None when off)."""
        focus = self._focus(node)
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
        df, change = _run(node.df, [t])
        child = _Node((*node.steps, t), df, self.quality.rescore(df, node.scored, change))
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
        self._given, self._at_root = root, {}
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


def _term(quality: QualityFunction, terms: tuple[int, ...]) -> QualityFunction | None:
    """What a block's candidates must repair: the terms that made it (None, a partition group: everything)."""
    if not terms:
        return None
    made = quality.terms()
    return made[terms[0]] if len(terms) == 1 else WeightedSum(tuple((1.0, made[i]) for i in terms))


def _kind(quality: QualityFunction, terms: tuple[int, ...]) -> str:
    """Which learned pruner a block's candidates go to (`Pruners`): the kind of the first term that made it."""
    return type(quality.terms()[terms[0]]).__name__ if terms else "group"


def _report(
    index: int, round_no: int, block: Block, c: _Counters, seconds: float, before: float, after: float, steps: int
) -> BlockReport:
    """What one searched block did: the serial and the parallel search report it alike."""
    return BlockReport(
        index, round_no, block.source, len(block.rows), c.candidates, c.evaluated, c.static, c.learned, seconds,
        before, after, steps,
    )  # fmt: skip


def _applied(
    current: pd.DataFrame, steps: Sequence[Transformation], quality: QualityFunction, table_score: Scored
) -> tuple[pd.DataFrame, tuple[Transformation, ...], Scored]:
    """The table with a block's steps, the steps and the table's score; or the table as it was, no steps and
    its score, where the steps lower the table's quality. A block's program is judged on the block, but a
    step keyed by a group's value (``if key = 1: name := ...``) rewrites that group's rows outside the block
    too, and a block holding mostly the group's wrong rows can make the wrong value look right."""
    if not steps:
        return current, (), table_score
    after, change = _run(current, steps)
    score = quality.rescore(after, table_score, change)
    return (after, tuple(steps), score) if score.value >= table_score.value else (current, (), table_score)


def _working_copy(df: pd.DataFrame) -> pd.DataFrame:
    """The table with text held as plain Python objects: the same values, but small blocks of it factorise
    and copy several times faster than Arrow-backed strings, and search does that for every candidate."""
    text = [c for c in df.columns if pd.api.types.is_string_dtype(df[c].dtype) and df[c].dtype != object]
    return df.astype(dict.fromkeys(text, object)) if text else df


def _signature(df: pd.DataFrame) -> str:
    """The block's content: its rows' labels, its columns' types and its values (by `repr`, which pandas'
    per-column hashing took 10 times as long to give for the one-row blocks of rare values)."""
    content = (df.index.tolist(), [str(t) for t in df.dtypes], df.to_numpy(dtype=object).tolist())
    return hashlib.sha1(repr(content).encode()).hexdigest()


def _start(
    df: pd.DataFrame, quality: QualityFunction, templates: Sequence[Template], config: SearchConfig
) -> tuple[float, Pruners | None, pd.DataFrame, SearchResult, ActiveDomain, Scored]:
    """What the serial and the parallel search both begin from (the same start is half of the same program):
    the clock, the pruners, a working copy, the empty result, the active domain and the table's score."""
    if not df.index.is_unique:
        raise ValueError("search needs a DataFrame with a unique index (blocks and the edit penalty align rows by it)")
    started = time.perf_counter()
    start = LearnedPruner(config.prune_threshold, config.explore, seed=config.seed) if config.learned_pruning else None
    pruners = Pruners(start) if start is not None else None
    domain = active_domain(df, sorted({a for t in templates for a in t.attributes()}))
    current = _working_copy(df)
    scored = quality.rescore(current)
    return started, pruners, current, SearchResult(Program(), scored.value, 0.0), domain, scored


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
    started, pruners, current, result, domain, table_score = _start(df, quality, templates, config)
    program = result.program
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
            pruner = pruners.of(_kind(quality, block.terms)) if pruners is not None else None
            if pruner is not None:
                pruner.reseed(sig)
            runner = _BlockSearch(
                block_quality, templates, config, pruner, stop, domain, _term(block_quality, block.terms)
            )
            t0 = time.perf_counter()
            root = _root(view, block_quality)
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
    best = runner.run(_root(df, quality))
    return Program(best.steps), best.score, runner.counters
