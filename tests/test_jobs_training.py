"""The training job's parts: payload -> TrainingRequest, the request's checks, stopping between steps, and a
training child that dies with its worker."""

from __future__ import annotations

import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from rlqopt.connectors.duckdb import DuckDBConnector
from rlqopt.connectors.settings import REPO_ROOT
from rlqopt.optimizer.learned import TrainConfig
from rlqopt.optimizer.training.pipeline import train_model
from rlqopt.optimizer.training.request import RequestError, ThrottledProgress, TrainingRequest, TrainingStopped
from rlqopt.server.api.schemas.models import TrainRequest
from rlqopt.server.jobs.training_job import training_request
from rlqopt.server.workloads.resolve import UnknownWorkloadError, resolve_workload, tpch_workload
from tests.api_support import process_gone
from tests.workload_fixtures import TPCH_SF


def test_a_cost_objective_names_the_cost_model_and_latency_pretrains_on_one() -> None:
    cost = training_request(
        TrainRequest.model_validate({"workload": "tpch", "objective": "cm2", "sf": 0.1}).model_dump()
    )
    assert (cost.objective, cost.cost_model, cost.workload) == ("cost", "cm2", "tpch")
    body = {"objective": "latency", "cost_model": "cm3", "seed": 4, "latency": {"repeats": 2, "queries": 5}}
    latency = training_request(TrainRequest.model_validate(body).model_dump())
    assert (latency.objective, latency.cost_model, latency.latency_queries) == ("latency", "cm3", 5)
    assert latency.latency.repeats == 2 and latency.latency.seed == 4 == latency.train.seed
    assert training_request(TrainRequest(objective="latency").model_dump()).cost_model == "cm1"


def test_a_request_survives_the_trip_to_the_child_and_names_its_bad_option() -> None:
    request = TrainingRequest(workload="tpch", objective="latency", train=TrainConfig(hidden=(16, 8), updates=7))
    assert TrainingRequest.from_dict(request.to_dict()) == request
    for kwargs, option in (
        ({"split": "odd"}, "split"),
        ({"objective": "speed"}, "objective"),
        ({"fold": -1}, "fold"),
        ({"cost_model": "cm9"}, "cost-model"),
    ):
        with pytest.raises(RequestError) as caught:
            TrainingRequest(**kwargs)  # type: ignore[arg-type]
        assert caught.value.option == option
    with pytest.raises(UnknownWorkloadError, match="tpcds"):
        resolve_workload("tpcds", None)


def test_training_stops_at_the_next_step_when_asked(tpch_duck: DuckDBConnector) -> None:
    steps: list[str] = []
    progress = ThrottledProgress(lambda kind, data: steps.append(kind), interval_s=0.0)
    request = TrainingRequest(workload="tpch", train_queries=4, train=TrainConfig(updates=10_000))
    with pytest.raises(TrainingStopped):
        train_model(
            tpch_duck, tpch_workload(TPCH_SF), request, progress,
            should_stop=lambda: progress.name == "training" and progress.done >= 5,
        )  # fmt: skip
    assert progress.name == "training" and progress.done == 5


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads process states from /proc")
def test_a_training_child_dies_when_its_worker_is_sigkilled() -> None:
    """A parent that SIGKILL leaves no chance to clean up; the child, with no pipe to notice it by, still dies."""
    child = textwrap.dedent(
        """
        import os, time
        from rlqopt.server.jobs.training_child import exit_with_parent
        exit_with_parent(int(os.environ["PARENT"]))
        time.sleep(120)
        """
    )
    parent = textwrap.dedent(
        f"""
        import os, subprocess, sys, time
        env = {{**os.environ, "PARENT": str(os.getpid())}}
        p = subprocess.Popen([sys.executable, "-c", {child!r}], env=env, stdout=subprocess.DEVNULL)
        print(p.pid, flush=True)
        time.sleep(120)
        """
    )
    proc = subprocess.Popen([sys.executable, "-c", parent], cwd=REPO_ROOT, stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        pid = int(proc.stdout.readline())
        time.sleep(1.0)  # let the child import and arm the death signal
        assert not process_gone(pid)
        proc.kill()
        proc.wait(timeout=10)
        deadline = time.monotonic() + 10
        while not process_gone(pid) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert process_gone(pid), f"child {pid} outlived its SIGKILLed parent"
    finally:
        proc.kill()
