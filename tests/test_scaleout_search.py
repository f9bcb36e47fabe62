"""The block-parallel search finds the serial search's program: in-process (the speculative schedule alone),
on Ray with 2 local CPUs (a generated table and hospital), and when a Ray worker is killed mid-search."""

from __future__ import annotations

import os
import signal
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import pandas as pd
import pytest

from rlqopt.cleaning import parallel_search, parse_spec, search
from rlqopt.cleaning.parallel_search import PROBE_BLOCKS, search_parallel
from rlqopt.cleaning.quality.base import CellMask, QualityFunction
from rlqopt.cleaning.search import SearchProgress, SearchResult
from rlqopt.cleaning.spec import BoundSpec
from rlqopt.cleaning.synthetic import DirtyTable, dirty_table
from rlqopt.connectors.scaleout import ray_available
from rlqopt.connectors.scaleout.runtime import LocalPool, Task, start

T = TypeVar("T")
needs_ray = pytest.mark.skipif(not ray_available(), reason="ray is not installed (the `distributed` extra)")


@pytest.fixture(scope="module")
def table() -> DirtyTable:
    return dirty_table(entities=60, rows_per_entity=6, attributes=3, error_rate=0.05, seed=11)


def _bound(df: pd.DataFrame, table: DirtyTable) -> BoundSpec:
    spec = {"constraints": [{"fd": f} for f in table.fds()], "derive_templates": True}
    return parse_spec(spec).bind(df)


@pytest.fixture(scope="module")
def serial(table: DirtyTable) -> SearchResult:
    bound = _bound(table.dirty, table)
    return search(table.dirty, bound.quality, bound.templates, bound.config)


@pytest.fixture(scope="module")
def ray_local() -> Iterator[None]:
    if not ray_available():
        pytest.skip("ray is not installed (the `distributed` extra)")
    import ray

    start(2)
    yield
    ray.shutdown()


def _same(a: SearchResult, b: SearchResult) -> None:
    assert len(a.program) > 0
    assert a.program == b.program
    assert a.score_after == b.score_after
    assert [r.evaluated for r in a.blocks] == [r.evaluated for r in b.blocks]


def test_speculative_schedule_in_process_is_the_serial_program(table: DirtyTable, serial: SearchResult) -> None:
    bound = _bound(table.dirty, table)
    progress: list[SearchProgress] = []
    found = search_parallel(
        table.dirty, bound.quality, bound.templates, bound.config, workers=2, executor=LocalPool(2),
        min_share=0.0, on_progress=progress.append,
    )  # fmt: skip
    _same(found, serial)
    assert len(progress) == len(found.blocks)


@dataclass
class _CountingPool(LocalPool):
    """The in-process pool, counting what is submitted to it (the workers' share of the search)."""

    submitted: int = 0

    def submit(self, fn: Callable[..., T], *args: Any) -> Task[T]:
        self.submitted += 1
        return super().submit(fn, *args)


def test_the_probe_keeps_cheap_blocks_in_process_and_never_starts_ray(
    table: DirtyTable, serial: SearchResult, monkeypatch: pytest.MonkeyPatch
) -> None:
    """min_share 1: the blocks' searches can never be all of the elapsed time, so the probe keeps the search
    in-process: no Ray pool is asked for, and each block is searched once (no speculative window)."""
    assert len(serial.blocks) > PROBE_BLOCKS  # else the probe never decides and this tests less
    searched: list[int] = []
    real = parallel_search.search_blocks

    def counted(*args: Any) -> list[parallel_search.BlockOutcome]:
        out = real(*args)
        searched.append(len(out))
        return out

    def no_ray(workers: int) -> Any:
        raise AssertionError("the probe kept the search in-process; no pool should be started")

    monkeypatch.setattr(parallel_search, "search_blocks", counted)
    monkeypatch.setattr(parallel_search, "ray_available", lambda: True)
    monkeypatch.setattr(parallel_search, "pool", no_ray)
    bound = _bound(table.dirty, table)
    alone = search_parallel(
        table.dirty, bound.quality, bound.templates, bound.config, workers=2, min_rows=0, min_share=1.0
    )
    assert alone.workers_from is None and alone.workers == 1
    assert sum(searched) == len(alone.blocks)
    _same(alone, serial)


def test_after_the_probe_the_workers_take_the_rest_with_the_serial_program(
    table: DirtyTable, serial: SearchResult, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A share the probe always clears, and no time limit: the switch comes exactly after PROBE_BLOCKS."""
    monkeypatch.setattr(parallel_search, "PROBE_SECONDS", float("inf"))
    bound = _bound(table.dirty, table)
    handed = _CountingPool(2)
    found = search_parallel(
        table.dirty, bound.quality, bound.templates, bound.config, workers=2, executor=handed, min_share=1e-9
    )
    assert found.workers_from == PROBE_BLOCKS and found.workers == 2 and handed.submitted > 0
    _same(found, serial)
    spread = search_parallel(
        table.dirty, bound.quality, bound.templates, bound.config, workers=2, executor=_CountingPool(2), min_share=0
    )
    assert spread.workers_from == 0
    _same(spread, serial)


def test_below_the_size_threshold_the_search_is_serial(table: DirtyTable, serial: SearchResult) -> None:
    bound = _bound(table.dirty, table)
    found = search_parallel(table.dirty, bound.quality, bound.templates, bound.config, workers=2, min_rows=10**9)
    _same(found, serial)


@needs_ray
def test_ray_two_workers_find_the_serial_program(table: DirtyTable, serial: SearchResult, ray_local: None) -> None:
    bound = _bound(table.dirty, table)
    found = search_parallel(
        table.dirty, bound.quality, bound.templates, bound.config, workers=2, min_rows=0, min_share=0.0
    )
    assert found.workers_from == 0
    _same(found, serial)


@needs_ray
def test_ray_on_hospital_finds_the_serial_program(hospital_dir: Path, ray_local: None) -> None:
    dirty = pd.read_csv(hospital_dir / "dirty.csv", dtype=str, keep_default_na=False)
    bound = parse_spec({"fd_file": str(hospital_dir / "fd_rules.txt")}).bind(dirty)
    expected = search(dirty, bound.quality, bound.templates, bound.config)
    found = search_parallel(dirty, bound.quality, bound.templates, bound.config, workers=2, min_rows=0, min_share=0.0)
    _same(found, expected)


class _KillsItsWorkerOnce(QualityFunction):
    """The wrapped function, except that the first score computed outside the test process SIGKILLs the
    Ray worker computing it (a marker file makes it once per test): the task must be re-run elsewhere."""

    def __init__(self, inner: QualityFunction, marker: Path, driver: int) -> None:
        self.inner, self.marker, self.driver = inner, marker, driver
        self.name, self.separability = inner.name, inner.separability

    def attributes(self) -> tuple[str, ...]:
        return self.inner.attributes()

    def score(self, df: pd.DataFrame) -> float:
        if os.getpid() != self.driver and not self.marker.exists():
            self.marker.write_text(str(os.getpid()))
            os.kill(os.getpid(), signal.SIGKILL)
        return self.inner.score(df)

    def violations(self, df: pd.DataFrame) -> CellMask:
        return self.inner.violations(df)

    def restrict(self, index: pd.Index) -> QualityFunction:
        return _KillsItsWorkerOnce(self.inner.restrict(index), self.marker, self.driver)

    def terms(self) -> list[QualityFunction]:
        return self.inner.terms()


@needs_ray
def test_a_worker_killed_mid_search_gives_the_same_program(
    table: DirtyTable, serial: SearchResult, ray_local: None, tmp_path: Path
) -> None:
    bound = _bound(table.dirty, table)
    marker = tmp_path / "killed"
    quality = _KillsItsWorkerOnce(bound.quality, marker, os.getpid())
    found = search_parallel(table.dirty, quality, bound.templates, bound.config, workers=2, min_rows=0, min_share=0.0)
    assert marker.exists() and int(marker.read_text()) != os.getpid()  # a worker did die
    _same(found, serial)
