"""The training child of a job on PostgreSQL data: `python -m rlqopt.server.jobs.training_child`, its spec on stdin.

It prints one JSON record per progress event (``{"kind": ..., "data": ...}``) for the worker to relay,
and anything else (errors) as plain lines. Before any work it arranges to die with the worker
(`exit_with_parent`): a worker that is SIGKILLed cannot terminate its children, and a training that
nobody will register only burns CPU and could race a re-run writing the same model directory.
"""

from __future__ import annotations

import ctypes
import json
import os
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

from rlqopt.connectors import ConnectorError, Settings, connect

PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def exit_with_parent(parent_pid: int) -> None:
    """Be killed when the process ``parent_pid`` (the worker that started this one) dies.

    On Linux the kernel does it (prctl PR_SET_PDEATHSIG, SIGKILL); elsewhere a daemon thread polls the
    parent id. The check after arming covers a parent that died before the signal was armed.
    """
    if sys.platform.startswith("linux"):
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) != 0:
            raise OSError(ctypes.get_errno(), "prctl(PR_SET_PDEATHSIG) failed")
    else:

        def watch() -> None:
            while os.getppid() == parent_pid:
                time.sleep(0.5)
            os._exit(1)

        threading.Thread(target=watch, daemon=True, name="parent-watch").start()
    if os.getppid() != parent_pid:
        os._exit(1)


def _emit(kind: str, data: dict[str, Any]) -> None:
    print(json.dumps({"kind": kind, "data": data}), flush=True)


def main() -> int:
    spec = json.loads(sys.stdin.read())
    exit_with_parent(int(spec["parent_pid"]))
    # Heavy imports after the parent check: torch takes seconds to load.
    from rlqopt.optimizer.training.pipeline import train_model
    from rlqopt.optimizer.training.request import ThrottledProgress, TrainingRequest
    from rlqopt.optimizer.training.workload import Workload

    request = TrainingRequest.from_dict(spec["request"])
    workload = Workload.from_dict(spec["workload"])
    try:
        connector = connect(Settings(backend="postgres", pg_dsn=spec["dsn"]))
        try:
            learned = train_model(connector, workload, request, ThrottledProgress(_emit))
        finally:
            connector.close()
    except (ValueError, ConnectorError) as exc:
        print(f"error: {exc}", flush=True)
        return 2
    learned.metrics.update(spec.get("metadata", {}))
    learned.save(Path(spec["out"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
