"""Which planner to use right now: the job store's active learned model, or the configured classical enumerator.

`POST /v1/models/{id}/activate` records the active model in Postgres so every
process sees it; this module turns that record into something `plan_query`
takes, loaded against the database being planned for. A model that cannot be
used (its files gone, a different schema) must never stop planning: the caller
gets None and falls back to its classical enumerator, and the reason is logged
once per model and reason rather than once per statement.
"""

from __future__ import annotations

import logging
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import psycopg

from rlqopt.connectors import Connector
from rlqopt.optimizer.api import default_estimator
from rlqopt.optimizer.arms.model import ArmModel
from rlqopt.optimizer.cardinality import Estimator
from rlqopt.optimizer.correction import CorrectedEstimator
from rlqopt.optimizer.enumerators import Enumerator
from rlqopt.optimizer.model_store import load_served
from rlqopt.rl import ModelLoadError
from rlqopt.server.jobs.store import JobStore, ModelRecord

log = logging.getLogger("rlqopt.models")


@dataclass(frozen=True)
class PlannerChoice:
    """The `enumerator`, `cost_model` and `estimator` arguments for plan_query, and which planner they are.

    A learned model was trained to minimise one cost model, so it brings that cost model with it; one trained on
    measured latency also brings its cardinality correction (the estimator it plans with) and its arm model
    (which the serving guard asks what each hint-set arm of a statement will cost).
    """

    enumerator: str | Enumerator
    cost_model: str
    planner: str  # "learned" or the classical enumerator's name
    model_id: uuid.UUID | None = None
    estimator: Estimator | None = None  # None: plan_query's default (the serving statistics estimator)
    arms: ArmModel | None = None


def classical(enumerator: str, cost_model: str) -> PlannerChoice:
    return PlannerChoice(enumerator, cost_model, enumerator)


def model_choice(record: ModelRecord, connector: Connector) -> PlannerChoice:
    """Plan with this stored model on `connector`'s database; raises rl.ModelLoadError if it cannot."""
    return directory_choice(Path(record.path), connector, record.id)


def directory_choice(path: Path, connector: Connector, model_id: uuid.UUID | None = None) -> PlannerChoice:
    """Plan with the model saved at `path` (`rlqopt proxy --model PATH`); raises rl.ModelLoadError if it cannot."""
    served = load_served(path, connector)
    estimator: Estimator | None = None
    if served.correction is not None:
        try:
            estimator = CorrectedEstimator(default_estimator(connector), served.correction)
        except ValueError as exc:  # fitted for another estimator than the one this server plans with
            raise ModelLoadError(f"model at {path}: {exc}") from None
    planner = served.planner
    return PlannerChoice(
        planner.enumerator(), planner.model.cost_model.name, planner.name, model_id, estimator, served.arms
    )


def active_choice(record: ModelRecord | None, connector: Connector) -> tuple[PlannerChoice | None, str | None]:
    """The active model (`record`, from `JobStore.active_model()`) loaded for `connector`, or None and why not."""
    if record is None:
        return None, "no model is active"
    try:
        return model_choice(record, connector), None
    except ModelLoadError as exc:
        return None, f"the active model {record.id} cannot be used: {exc}"


class ActiveModel:
    """The store's active model as a `PlannerChoice`, for callers that plan many statements (the proxy).

    The store is asked at most once per `ttl_s`, so activating another model takes effect within that time
    without a database round trip per statement; loaded models are cached by optimizer.model_store.
    """

    def __init__(self, store: JobStore, *, ttl_s: float = 5.0, clock: Callable[[], float] = time.monotonic) -> None:
        if ttl_s < 0:
            raise ValueError(f"ttl_s must be >= 0, got {ttl_s}")
        self._store = store
        self._ttl_s = ttl_s
        self._clock = clock
        self._lock = threading.Lock()
        self._record: ModelRecord | None = None
        self._asked_at: float | None = None
        self._logged: set[tuple[uuid.UUID | None, str]] = set()

    def _log_once(self, model_id: uuid.UUID | None, reason: str) -> None:
        with self._lock:
            if (model_id, reason) in self._logged:
                return
            self._logged.add((model_id, reason))
        log.warning("planning with the classical enumerator: %s", reason)

    def record(self) -> ModelRecord | None:
        now = self._clock()
        with self._lock:
            if self._asked_at is not None and now - self._asked_at < self._ttl_s:
                return self._record
        try:
            record = self._store.active_model()
        except psycopg.Error as exc:  # the pool's timeout is one too: the store being down must not stop planning
            self._log_once(None, f"cannot read the active model from the job store: {exc}")
            record = None
        with self._lock:
            self._record, self._asked_at = record, now
        return record

    def choice(self, connector: Connector) -> PlannerChoice | None:
        """The active model loaded for `connector`'s database, or None (no active model, or it cannot be used)."""
        record = self.record()
        choice, why = active_choice(record, connector)
        if choice is None and record is not None and why is not None:
            self._log_once(record.id, why)
        return choice


class DirectoryModel:
    """A model directory as a `PlannerChoice` source (`rlqopt proxy --model PATH`), logging a refusal once."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._refused: set[str] = set()

    def choice(self, connector: Connector) -> PlannerChoice | None:
        try:
            return directory_choice(self.path, connector)
        except ModelLoadError as exc:
            if str(exc) not in self._refused:
                self._refused.add(str(exc))
                log.warning("planning with the classical enumerator: %s", exc)
            return None


def model_source(spec: str, store: JobStore | None) -> Callable[[Connector], PlannerChoice | None] | None:
    """What `--model` / RLQOPT_PROXY_MODEL names, as the proxy's `choose`: "" none, "active" the job store's
    active model (following activations), a model id from the store, or a model directory."""
    if not spec:
        return None
    if spec == "active" or _is_uuid(spec):
        if store is None:
            raise ValueError(f"--model {spec} needs the job database (RLQOPT_JOBS_DSN) to look the model up")
        if spec == "active":
            return ActiveModel(store).choice
        record = store.get_model(uuid.UUID(spec))
        if record is None:
            raise ValueError(f"no model {spec} in the job database (see GET /v1/models)")
        return DirectoryModel(Path(record.path)).choice
    path = Path(spec)
    if not path.is_dir():
        raise ValueError(f"--model {spec}: not a model directory, a model id or 'active'")
    return DirectoryModel(path).choice


def _is_uuid(text: str) -> bool:
    try:
        uuid.UUID(text)
    except ValueError:
        return False
    return True
