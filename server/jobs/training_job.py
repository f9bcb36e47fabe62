"""The training job: run `optimizer.training.pipeline.train_model` for a job payload, then register the saved model.

Where it runs depends on the data engine:

* DuckDB: in the worker, on the worker's own connector. `rlqopt serve --backend duckdb` holds the
  database file, and DuckDB lets no other process open it, so a child process could not read it.
  A cancel is seen at the next step (a query sampled, a gradient step, an execution).
* PostgreSQL: in a child process (`server.jobs.training_child`), so a cancel stops it at once
  (terminate) and torch's memory is returned when it ends. The child asks the kernel to kill it
  when the worker dies, so a SIGKILLed worker leaves no training behind it.

Either way, progress arrives as "phase"/"progress" events. The model directory is named after the
job, so a re-run after a worker crash finds a finished model and registers it instead of training twice.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
from collections import deque
from pathlib import Path
from typing import Any

from rlqopt.connectors.base import Connector, ConnectorError
from rlqopt.connectors.settings import REPO_ROOT, Settings
from rlqopt.optimizer.latency import LatencyConfig
from rlqopt.optimizer.learned import TrainConfig
from rlqopt.optimizer.training.pipeline import train_model
from rlqopt.optimizer.training.request import ThrottledProgress, TrainingRequest, TrainingStopped
from rlqopt.optimizer.training.workload import Workload
from rlqopt.server.jobs.store import Job, JobStore, jobs_dsn
from rlqopt.server.jobs.worker import JobContext, JobFailed, JobInterrupted
from rlqopt.server.workloads.resolve import BUILTIN, UnknownWorkloadError, resolve_workload
from rlqopt.server.workloads.store import WorkloadStore

MANIFEST = "manifest.json"
_TAIL = 20


def training_request(payload: dict[str, Any]) -> TrainingRequest:
    """The `TrainingRequest` for a job payload (validated by the API's TrainRequest).

    ``objective`` names the cost model the planner minimises, or "latency": pre-train on
    ``cost_model`` (default cm1), then fine-tune on measured executions.
    """
    latency_objective = payload["objective"] == "latency"
    latency = dict(payload.get("latency") or {})
    queries = latency.pop("queries", None)
    return TrainingRequest(
        workload=payload["workload"],
        cost_model=(payload.get("cost_model") or "cm1") if latency_objective else payload["objective"],
        objective="latency" if latency_objective else "cost",
        split=payload["split"],
        fold=payload["fold"],
        train_queries=payload.get("train_queries"),
        train=TrainConfig(episodes=payload["episodes"], updates=payload["updates"], seed=payload["seed"]),
        latency=LatencyConfig(**latency, seed=payload["seed"]),
        latency_queries=queries,
    )


def _metrics(out: Path) -> dict[str, Any]:
    manifest: dict[str, Any] = json.loads((out / MANIFEST).read_text())
    metrics: dict[str, Any] = manifest.get("metrics", {})
    return metrics


def run_training(
    job: Job, ctx: JobContext, store: JobStore, settings: Settings, connector: Connector
) -> dict[str, Any]:
    payload = job.payload
    out = Path(settings.models_dir) / f"dq-{job.id}"
    if not (out / MANIFEST).is_file():
        request = training_request(payload)
        workload = _workload(payload, settings)
        if settings.backend == "duckdb":
            _train_in_process(ctx, connector, workload, request, out, payload)
        else:
            _train_in_child(ctx, workload, request, settings, out, payload)
    metrics = _metrics(out)
    model = store.add_model(
        model_id=job.id,
        job_id=job.id,
        workload=payload["workload"],
        split=payload["split"],
        objective=payload["objective"],
        path=str(out),
        metrics=metrics,
    )
    return {"model_id": str(model.id), "path": str(out), "metrics": metrics}


def _workload(payload: dict[str, Any], settings: Settings) -> Workload:
    """The payload's workload: a benchmark, or one read from the workload store in the job database."""
    name = payload["workload"]
    try:
        if name in BUILTIN:
            return resolve_workload(name, None, sf=payload["sf"])
        store = WorkloadStore(jobs_dsn(settings))
        try:
            return resolve_workload(name, store)
        finally:
            store.close()
    except (UnknownWorkloadError, ConnectorError) as exc:
        raise JobFailed(str(exc)) from None


def _metadata(payload: dict[str, Any]) -> dict[str, Any]:
    """What the model's metrics record of the payload beyond the request: the scale a tpch workload was drawn for."""
    return {"sf": payload["sf"]} if payload["workload"] == "tpch" else {}


def _train_in_process(
    ctx: JobContext, connector: Connector, workload: Workload, request: TrainingRequest, out: Path,
    payload: dict[str, Any],
) -> None:  # fmt: skip
    ctx.report("phase", phase="training", where="worker process")
    progress = ThrottledProgress(lambda kind, data: ctx.report(kind, **data))
    try:
        learned = train_model(connector, workload, request, progress, ctx.should_stop)
    except TrainingStopped:
        ctx.raise_if_stopped()
        raise JobInterrupted("training stopped") from None
    except (ValueError, ConnectorError) as exc:
        raise JobFailed(str(exc)) from None
    learned.metrics.update(_metadata(payload))
    learned.save(out)


def _train_in_child(
    ctx: JobContext, workload: Workload, request: TrainingRequest, settings: Settings, out: Path,
    payload: dict[str, Any],
) -> None:  # fmt: skip
    spec = {
        "request": request.to_dict(),
        "workload": workload.to_dict(),
        "metadata": _metadata(payload),
        "dsn": settings.pg_dsn,  # on stdin, not in argv: `ps` shows argv to every user
        "out": str(out),
        "parent_pid": os.getpid(),
    }
    command = [sys.executable, "-m", "rlqopt.server.jobs.training_child"]
    # The child imports the tree this worker runs (REPO_ROOT: the checkout or site-packages), from the worker's
    # working directory, so relative settings mean the same in both.
    path = os.pathsep.join(p for p in (str(REPO_ROOT), os.environ.get("PYTHONPATH", "")) if p)
    proc = subprocess.Popen(
        command, env={**os.environ, "PYTHONPATH": path}, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True, errors="replace",
    )  # fmt: skip
    ctx.report("phase", phase="training", where="child process", pid=proc.pid)
    assert proc.stdin is not None
    proc.stdin.write(json.dumps(spec))
    proc.stdin.close()
    tail: deque[str] = deque(maxlen=_TAIL)

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            if not line.strip():
                continue
            try:
                record = json.loads(line)
                ctx.report(record["kind"], **record["data"])
            except (ValueError, KeyError, TypeError):
                tail.append(line.rstrip())
                ctx.report("output", line=line.rstrip()[:500])

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    while proc.poll() is None:
        if ctx.should_stop():
            proc.terminate()
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            reader.join(timeout=5)
            ctx.raise_if_stopped({"output": list(tail)})
        try:
            proc.wait(timeout=0.5)
        except subprocess.TimeoutExpired:
            continue
    reader.join(timeout=5)
    if proc.returncode != 0:
        raise JobFailed(f"training exited with status {proc.returncode}: " + " | ".join(list(tail)[-5:]))
