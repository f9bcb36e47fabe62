"""Block-parallel AlphaClean search that returns the serial search's program, whatever the worker count.

The serial search (`cleaning.search`) visits a round's blocks in order, and each block sees two things
the blocks before it changed: the table (their programs are applied to all of it) and the learned pruner
of its kind (refitted between the blocks of that kind). This search speculates. It sends a window of the
pending blocks to workers at once, each searched against the table and the pruner weights as they stand
when the window is sent, and accepts the results strictly in block order, at the point where the serial
search would reach each block: a result stands when the block's rows still hash as they did when it was
sent (no earlier program touched them) and its kind's pruner has not been refitted since; the first that
fails sends a new window from there. Accepting replays the serial bookkeeping in the same order (apply to
the table, hand the pruner the block's outcomes, refit, report progress), so the program is the serial one
by construction, not by luck of scheduling. A block's exploration draws come from its own content
(`LearnedPruner.reseed`), which is what makes its search independent of where it runs.

The window grows while whole windows are accepted and shrinks after a miss, so early blocks, after which
the pruner refits often, waste little, and later ones run many to a task. Each task gets only its blocks'
rows; the quality function, templates and domain go to the object store once per search. Cancellation
is honoured between blocks (a block already sent finishes), and small tables never pay Ray's start-up:
below `min_rows` (setting ``parallel_min_rows``) this is the serial search.

Workers can only take over the blocks' own searches; applying each accepted program to the table stays
with the coordinator, as it must for the serial program. So workers save at most the blocks' search time
S, out of the serial time C + S (C: the coordinator's own work), and shipping the blocks costs them more
than that when S is small (the 1M-row FD table of docs/results/scale-out.md: S is 5% of the time, and the
search on Ray to the end takes twice the serial time). So the search probes first, in this process
(`LocalPool`, one block at a time, nothing shipped): once `PROBE_BLOCKS` blocks are accepted or
`PROBE_SECONDS` have passed, it moves to the workers only if S was at least `min_share` (setting
``parallel_min_share``; 0: workers from the start) of the time; else it goes on in-process, and never
starts Ray. Either way it runs the same pure block searches under the same acceptance rules, so the
program is the serial one; `SearchResult.workers_from` says from which block workers searched.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from rlqopt.cleaning.blocks import Block, partition
from rlqopt.cleaning.program import Program
from rlqopt.cleaning.pruning import Pruners
from rlqopt.cleaning.quality.base import QualityFunction
from rlqopt.cleaning.search import (
    SearchConfig,
    SearchProgress,
    SearchResult,
    _applied,
    _BlockSearch,
    _Counters,
    _kind,
    _report,
    _root,
    _signature,
    _start,
    _term,
    search,
)
from rlqopt.cleaning.templates import ActiveDomain, Template
from rlqopt.cleaning.transformations import Transformation
from rlqopt.connectors.scaleout import Pool, Task, local_pool, pool, ray_available
from rlqopt.connectors.settings import get_settings

_TASKS_PER_WORKER = 2
_MAX_WINDOW_PER_WORKER = 256
PROBE_BLOCKS = 16  # accepted blocks after which the search judges whether workers can pay for themselves
PROBE_SECONDS = 5.0  # or this long, whichever comes first (a table of few, long blocks decides after one)


@dataclass(frozen=True)
class BlockOutcome:
    """What searching one block produced: its program, scores, counters and the pruner's new outcomes."""

    steps: tuple[Transformation, ...]
    score_before: float
    score_after: float
    counters: _Counters
    features: list[np.ndarray]
    labels: list[bool]
    seconds: float


@dataclass(frozen=True)
class _Shared:
    quality: QualityFunction
    templates: Sequence[Template]
    config: SearchConfig
    domain: ActiveDomain


def search_blocks(
    frame: pd.DataFrame,
    blocks: Sequence[tuple[np.ndarray, str, tuple[int, ...]]],
    shared: _Shared,
    pruners: Pruners | None,
) -> list[BlockOutcome]:
    """Search each block of `frame` (positions into it, and the block's signature) as the serial search would
    at that point: a pure function of its arguments, so a retried task returns the same outcomes."""
    out = []
    for rows, sig, terms in blocks:
        t0 = time.perf_counter()
        view = frame.iloc[rows]
        quality = shared.quality.restrict(view.index)
        local = pruners.of(_kind(shared.quality, terms)).fresh() if pruners is not None else None
        if local is not None:
            local.reseed(sig)
        runner = _BlockSearch(quality, shared.templates, shared.config, local, lambda: False, shared.domain,
                              _term(quality, terms))  # fmt: skip
        root = _root(view, quality)
        best = runner.run(root)
        features, labels = (local.features, local.labels) if local is not None else ([], [])
        out.append(
            BlockOutcome(
                best.steps, root.score, best.score, runner.counters, features, labels, time.perf_counter() - t0
            )
        )
    return out


@dataclass
class _Sent:
    """A speculated block: the signature and pruner state it was searched with, and where its outcome is."""

    sig: str
    fitted_on: int
    task: Task[list[BlockOutcome]]
    position: int


def _chunks(sizes: Sequence[int], parts: int) -> list[range]:
    """Contiguous ranges of `sizes`' indices with about equal totals (at most `parts` of them)."""
    total, bounds, acc = max(sum(sizes), 1), [0], 0
    for i, size in enumerate(sizes):
        acc += size
        if acc * parts >= total * len(bounds) and i + 1 < len(sizes):
            bounds.append(i + 1)
    bounds.append(len(sizes))
    return [range(a, b) for a, b in itertools.pairwise(bounds) if b > a]


@dataclass
class _Speculator:
    pool: Pool
    shared: _Shared
    pruners: Pruners | None
    handle: Any = None  # `shared` in the pool's object store

    def __post_init__(self) -> None:
        self.use(self.pool)

    def use(self, target: Pool) -> None:
        """Search the blocks still to come on `target` (see the module docstring)."""
        self.pool = target
        self.handle = target.put(self.shared)

    def send(self, current: pd.DataFrame, blocks: Sequence[Block], start: int, count: int) -> dict[int, _Sent]:
        """Search blocks[start:start+count] on the workers against `current` and the pruner as they are now."""
        chosen = list(range(start, min(start + count, len(blocks))))
        snapshot = self.pruners.snapshot() if self.pruners is not None else None
        sent: dict[int, _Sent] = {}
        for part in _chunks([len(blocks[i].rows) for i in chosen], self.pool.workers * _TASKS_PER_WORKER):
            members = [chosen[j] for j in part]
            rows = np.unique(np.concatenate([blocks[i].rows for i in members]))
            frame = current.iloc[rows]
            work = []
            for i in members:
                relative = np.searchsorted(rows, blocks[i].rows)
                work.append((relative, _signature(frame.iloc[relative]), blocks[i].terms))
            task = self.pool.submit(search_blocks, frame, work, self.handle, snapshot)
            for position, (i, (_, sig, terms)) in enumerate(zip(members, work, strict=True)):
                sent[i] = _Sent(sig, _fitted_on(self.pruners, self.shared.quality, terms), task, position)
        return sent


def _fitted_on(pruners: Pruners | None, quality: QualityFunction, terms: tuple[int, ...]) -> int:
    """The state of the pruner a block's search reads (its kind's): a block searched against another is redone."""
    return pruners.of(_kind(quality, terms)).fitted_on if pruners is not None else 0


def _cancel(sent: dict[int, _Sent]) -> None:
    for task in {id(s.task): s.task for s in sent.values()}.values():
        task.cancel()


def _go_parallel(speculator: _Speculator, result: SearchResult, workers: Pool) -> int:
    """Hand the blocks still to come to `workers`; the window to start from."""
    speculator.use(workers)
    result.workers, result.workers_from = workers.workers, len(result.blocks)
    return workers.workers * _TASKS_PER_WORKER


def search_parallel(
    df: pd.DataFrame,
    quality: QualityFunction,
    templates: Sequence[Template],
    config: SearchConfig | None = None,
    *,
    workers: int,
    min_rows: int | None = None,
    min_share: float | None = None,
    on_progress: Callable[[SearchProgress], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
    executor: Pool | None = None,
) -> SearchResult:
    """`cleaning.search`'s result, with each round's blocks searched on `workers` Ray workers.

    Serial below `min_rows` rows (default: the ``parallel_min_rows`` setting), with one worker, or
    without Ray; in-process throughout when the probe finds the block searches under `min_share` of
    the time (default: the ``parallel_min_share`` setting; 0: workers from the start). `executor`
    replaces the Ray pool, whatever the table's size (an in-process pool runs the speculative schedule
    without Ray, which the tests use to check the schedule itself).
    """
    config = config or SearchConfig()
    settings = get_settings()
    threshold = settings.parallel_min_rows if min_rows is None else min_rows
    share = settings.parallel_min_share if min_share is None else min_share
    if executor is None and (len(df) < threshold or workers <= 1 or not ray_available()):
        return search(df, quality, templates, config, on_progress=on_progress, should_stop=should_stop)
    stop = should_stop or (lambda: False)
    started, pruners, current, result, domain, table_score = _start(df, quality, templates, config)
    program = result.program
    probing = share > 0
    hand_over = not probing  # to the workers at the next send (share 0: the first)
    speculator = _Speculator(local_pool(), _Shared(quality, templates, config, domain), pruners)
    window = base_window = 1
    searching_s = 0.0  # the accepted blocks' own search time (the probe reads it)
    probe_from = time.perf_counter()
    searched: set[str] = set()
    for round_no in range(config.rounds):
        blocks = partition(current, quality, config.block_by)
        changed = False
        sent: dict[int, _Sent] = {}
        i = 0
        while i < len(blocks):
            block = blocks[i]
            sig = _signature(current.iloc[block.rows])
            if sig in searched:
                sent.pop(i, None)
                i += 1
                continue
            entry = sent.get(i)
            if entry is None or entry.sig != sig or entry.fitted_on != _fitted_on(pruners, quality, block.terms):
                if sent:  # a miss: what was sent after this block saw a table or pruner it will not see
                    _cancel(sent)
                    window = max(base_window, window // 2)
                if hand_over:  # the workers were chosen; started only now that a block is left for them
                    hand_over = False
                    window = base_window = _go_parallel(speculator, result, executor or pool(workers))
                sent = speculator.send(current, blocks, i, window)
                continue
            outcome = entry.task.result()[entry.position]
            del sent[i]
            if not sent and result.workers_from is not None:  # in-process, a window is searched serially at once
                window = min(window * 2, speculator.pool.workers * _MAX_WINDOW_PER_WORKER)
            searched.add(sig)
            current, steps, table_score = _applied(current, outcome.steps, quality, table_score)
            program = Program(program.steps + steps)
            changed |= bool(steps)
            if pruners is not None:
                pruner = pruners.of(_kind(quality, block.terms))
                pruner.features.extend(outcome.features)
                pruner.labels.extend(outcome.labels)
                pruner.fit()
            o = outcome
            report = _report(len(result.blocks), round_no, block, o.counters, o.seconds, o.score_before, o.score_after,
                             len(steps))  # fmt: skip
            result.blocks.append(report)
            searching_s += o.seconds
            if probing:
                elapsed = time.perf_counter() - probe_from
                if len(result.blocks) >= PROBE_BLOCKS or elapsed >= PROBE_SECONDS:
                    probing = False  # decided; nothing is pending (in-process, window 1: `sent` is empty here)
                    hand_over = searching_s >= share * elapsed
            if on_progress is not None:
                on_progress(SearchProgress(round_no, i + 1, len(blocks), len(program), outcome.score_after))
            i += 1
            if stop():
                result.stopped = True
                break
        _cancel(sent)
        if result.stopped or not changed:
            break
    result.program = program
    result.score_after = quality.score(current)
    result.seconds = time.perf_counter() - started
    return result
