"""The training job: run `rlqopt train` as a child process, then register the saved model.

The CLI command is the one public way to train (its sampling, fitting and held-out evaluation live
there), so the job drives it rather than re-assembling those steps. A child process also means a
cancel can stop training at once (terminate), and that torch's memory is returned when it ends.
The model directory is named after the job, so a re-run after a worker crash finds a finished
model and registers it instead of training twice.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
from collections import deque
from pathlib import Path
from typing import Any

from connectors.settings import REPO_ROOT, Settings
from server.jobs.store import Job, JobStore
from server.jobs.worker import JobContext, JobFailed

MANIFEST = "manifest.json"
_TAIL = 20


def train_args(payload: dict[str, Any], settings: Settings, out: Path) -> list[str]:
    """`rlqopt train` arguments for a job payload (validated by the API's TrainRequest)."""
    args = ["train", "--workload", payload["workload"], "--cost-model", payload["objective"]]
    args += ["--split", payload["split"], "--fold", str(payload["fold"]), "--seed", str(payload["seed"])]
    args += ["--episodes", str(payload["episodes"]), "--updates", str(payload["updates"]), "--out", str(out)]
    if payload["workload"] == "tpch":
        args += ["--sf", str(payload["sf"])]
    if payload.get("train_queries"):
        args += ["--train-queries", str(payload["train_queries"])]
    if settings.backend == "postgres":
        args += ["--dsn", settings.pg_dsn]
    else:
        args += ["--database", str(settings.duckdb_path)]
    return args


def _metrics(out: Path) -> dict[str, Any]:
    manifest: dict[str, Any] = json.loads((out / MANIFEST).read_text())
    metrics: dict[str, Any] = manifest.get("metrics", {})
    return metrics


def run_training(job: Job, ctx: JobContext, store: JobStore, settings: Settings) -> dict[str, Any]:
    payload = job.payload
    out = Path(settings.models_dir) / f"dq-{job.id}"
    if not (out / MANIFEST).is_file():
        _train(ctx, [sys.executable, "-m", "server.cli", *train_args(payload, settings, out)])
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


def _train(ctx: JobContext, command: list[str]) -> None:
    ctx.report("phase", phase="training", command=" ".join(command[2:]))
    proc = subprocess.Popen(
        command, cwd=REPO_ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, errors="replace"
    )
    tail: deque[str] = deque(maxlen=_TAIL)

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            if line.strip():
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
        raise JobFailed(f"rlqopt train exited with status {proc.returncode}: " + " | ".join(list(tail)[-5:]))
