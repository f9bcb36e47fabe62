"""The time budget of a latency training reaches every executing phase (`optimizer.training.budget`)."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from types import SimpleNamespace
from typing import cast

import pytest

from rlqopt.connectors import Connector
from rlqopt.connectors.duckdb import DuckDBConnector
from rlqopt.optimizer.latency import LatencyConfig
from rlqopt.optimizer.learned import TrainConfig
from rlqopt.optimizer.training import pipeline
from rlqopt.optimizer.training.budget import ExecutionBudget
from rlqopt.optimizer.training.pipeline import _executing_phases, train_model
from rlqopt.optimizer.training.request import Objective, ThrottledProgress, TrainingRequest
from rlqopt.server.workloads.resolve import tpch_workload
from tests.workload_fixtures import TPCH_SF


class Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def test_each_phase_gets_an_equal_share_of_what_is_left_and_unused_time_passes_on() -> None:
    clock = Clock()
    budget = ExecutionBudget(90.0, 3, clock)
    with budget.phase() as deadline:
        assert deadline == pytest.approx(130.0)  # a third of 90 s
        clock.now += 10.0  # finished early: 20 s pass on
    with budget.phase() as deadline:
        assert deadline == pytest.approx(110.0 + 40.0)  # half of the 80 s left
        clock.now += 45.0  # the last query ran 5 s past the deadline
    with budget.phase() as deadline:
        assert deadline == pytest.approx(155.0 + 35.0)  # all that is left, the overrun taken out
        clock.now += 50.0
    assert budget.left_s == 0.0 and budget.phases == 0


def test_the_last_phase_keeps_its_share_when_an_earlier_one_would_use_it_all() -> None:
    """One deadline for every phase let plan fine-tuning spend the whole budget, so no arm ever ran."""
    clock = Clock()
    budget = ExecutionBudget(60.0, 2, clock)
    with budget.phase() as deadline:
        assert deadline is not None
        clock.now = deadline  # the phase runs right up to its deadline
    with budget.phase() as deadline:
        assert deadline == pytest.approx(clock.now + 30.0)


def test_a_phase_after_an_overrun_still_gets_half_an_equal_share() -> None:
    clock = Clock()
    budget = ExecutionBudget(90.0, 3, clock)
    with budget.phase():
        clock.now += 100.0  # a slow last query and the gradient steps after it: the whole budget and more
    assert budget.left_s == 0.0
    with budget.phase() as deadline:
        assert deadline == pytest.approx(clock.now + 15.0)  # half of 90 / 3
        clock.now += 15.0
    with budget.phase() as deadline:
        assert deadline == pytest.approx(clock.now + 15.0)


def test_no_budget_no_deadline() -> None:
    budget = ExecutionBudget(None, 3, Clock())
    with budget.phase() as deadline:
        assert deadline is None


@pytest.mark.parametrize(
    ("objective", "correct", "arms", "dialect", "phases"),
    [
        ("cost", True, True, "postgres", 0),
        ("latency", True, True, "postgres", 3),
        ("latency", False, True, "postgres", 2),
        ("latency", True, True, "duckdb", 2),  # DuckDB has no hint-set arms
        ("latency", True, False, "postgres", 2),
    ],
)
def test_the_budget_is_shared_by_the_phases_that_will_run(
    objective: Objective, correct: bool, arms: bool, dialect: str, phases: int
) -> None:
    engine = cast(Connector, SimpleNamespace(dialect=dialect))
    request = TrainingRequest(
        workload="job", objective=objective, latency=LatencyConfig(correct_cardinalities=correct, arms=arms)
    )
    assert _executing_phases(request, engine) == phases


def test_a_budgeted_training_runs_each_counted_phase_on_a_deadline_of_its_own(
    tpch_duck: DuckDBConnector, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The wiring: `train_model` enters exactly the phases it counted (DuckDB: correction and fine-tuning)."""
    budgets: list[Recording] = []

    class Recording(ExecutionBudget):
        def __post_init__(self) -> None:
            super().__post_init__()
            self.deadlines: list[float | None] = []
            budgets.append(self)

        @contextmanager
        def phase(self) -> Iterator[float | None]:
            with super().phase() as deadline:
                self.deadlines.append(deadline)
                yield deadline

    monkeypatch.setattr(pipeline, "ExecutionBudget", Recording)
    latency = LatencyConfig(rounds=1, plans_per_query=2, repeats=1, updates=10, timeout_s=5.0, time_budget_s=600.0)
    request = TrainingRequest(
        workload="tpch", objective="latency", train_queries=4, latency=latency,
        train=TrainConfig(updates=20, refine_rounds=0, hidden=(16,)),
    )  # fmt: skip
    train_model(tpch_duck, tpch_workload(TPCH_SF), request, ThrottledProgress(lambda *_: None))
    [budget] = budgets
    assert len(budget.deadlines) == 2 and all(d is not None for d in budget.deadlines)
    assert budget.phases == 0
