"""Start or join Ray once per process, and run functions as retried tasks whose results come back in order.

Local by default: ``ray.init(num_cpus=workers)`` starts a private instance sized to the caller's worker
count. With ``RAY_ADDRESS`` (or ``RLQOPT_RAY_ADDRESS``) set, the process joins that cluster instead and
the worker count only bounds how many tasks a caller keeps in flight. A task that loses its worker (the
process killed, the node gone) is re-run by Ray up to ``parallel_task_retries`` times; the functions run
here are pure, so a re-run gives the same result.

`Pool.submit` returns a `Task` at once; `Task.result` blocks. Callers gather in submission order, so
what they compute never depends on which worker finished first. `local_pool` is the same interface run
eagerly in-process: the path taken without Ray, below the size threshold, or with one worker.
"""

from __future__ import annotations

import importlib.util
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Generic, Protocol, TypeVar

from rlqopt.connectors.settings import REPO_ROOT, get_settings

T = TypeVar("T")
T_co = TypeVar("T_co", covariant=True)
_lock = threading.Lock()
_START_ATTEMPTS = 5
_remote: dict[tuple[Callable[..., Any], int], Any] = {}


def ray_available() -> bool:
    """Whether the ``distributed`` extra is installed (Ray importable)."""
    return importlib.util.find_spec("ray") is not None


class Task(Protocol[T_co]):
    def result(self) -> T_co: ...

    def cancel(self) -> None: ...


@dataclass
class _Done(Generic[T]):
    value: T

    def result(self) -> T:
        return self.value

    def cancel(self) -> None:
        return None


@dataclass
class _RayTask(Generic[T]):
    ref: Any

    def result(self) -> T:
        import ray

        return ray.get(self.ref)

    def cancel(self) -> None:
        import ray

        ray.cancel(self.ref, force=False)


class Pool(Protocol):
    workers: int

    def put(self, value: Any) -> Any:
        """A handle to pass to many tasks; with Ray the value is stored once in the object store."""

    def submit(self, fn: Callable[..., T], *args: Any) -> Task[T]: ...


@dataclass
class LocalPool:
    """Runs each function at submission, in this process."""

    workers: int = 1

    def put(self, value: Any) -> Any:
        return value

    def submit(self, fn: Callable[..., T], *args: Any) -> Task[T]:
        return _Done(fn(*args))


@dataclass
class RayPool:
    workers: int
    retries: int

    def put(self, value: Any) -> Any:
        import ray

        return ray.put(value)

    def submit(self, fn: Callable[..., T], *args: Any) -> Task[T]:
        with _lock:
            remote = _remote.get((fn, self.retries))
            if remote is None:
                import ray

                remote = _remote[(fn, self.retries)] = ray.remote(max_retries=self.retries)(fn)
        return _RayTask(remote.remote(*args))


def local_pool() -> LocalPool:
    return LocalPool()


def start(workers: int) -> None:
    """Join the configured cluster, or start a local instance with `workers` CPUs; once per process."""
    import ray

    with _lock:
        if ray.is_initialized():
            return
        address = get_settings().ray_address
        options: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False, "configure_logging": False}
        if address:
            options["address"] = address
        else:  # workers import the packages from where this process did (a checkout is not on their path)
            options.update(address="local", num_cpus=workers, runtime_env={"env_vars": {"PYTHONPATH": str(REPO_ROOT)}})
        for attempt in range(_START_ATTEMPTS):
            try:
                ray.init(**options)
                return
            except Exception:  # Ray gives a raylet 30 s to register, a bound a loaded machine can miss
                ray.shutdown()
                if attempt + 1 == _START_ATTEMPTS:
                    raise


def pool(workers: int) -> Pool:
    """A Ray pool of `workers` when Ray is installed and more than one worker is asked for; else in-process."""
    if workers <= 1 or not ray_available():
        return LocalPool()
    start(workers)
    return RayPool(workers, get_settings().parallel_task_retries)
