"""Saved DQ models loaded against a live database, ready for `plan_query`.

A model's network only means something for the featurizer it was trained with,
and that featurizer is built from the schema of the database being planned for:
the same directory needs one load per database, and a database whose schema
differs from the training one must be refused (rl's `SchemaMismatchError`), not
planned on silently. Loading reads the catalog and deserialises weights, far
too slow for every statement a proxy plans, so loads are cached per connector
and keyed by the files' modification times: retraining into the same directory
is picked up on the next call, without a restart.
"""

from __future__ import annotations

import threading
import weakref
from dataclasses import dataclass
from pathlib import Path

from rlqopt.connectors import Connector
from rlqopt.optimizer.api import default_estimator
from rlqopt.optimizer.arms.model import ArmModel
from rlqopt.optimizer.correction import SelectivityCorrection
from rlqopt.optimizer.featurize import Featurizer, Schema
from rlqopt.optimizer.learned import LearnedPlanner, featurizer_config
from rlqopt.optimizer.trained import TrainedModel
from rlqopt.rl import ModelLoadError, read_manifest
from rlqopt.rl.persist import MANIFEST_NAME, WEIGHTS_NAME

Stamp = tuple[int, int]  # (manifest mtime_ns, weights mtime_ns)



@dataclass(frozen=True)
class ServedModel:
    """A model ready to serve: its planner, and what latency training added (None for a cost-model model)."""

    planner: LearnedPlanner
    correction: SelectivityCorrection | None
    arms: ArmModel | None


Outcome = ServedModel | ModelLoadError
_LOADED: weakref.WeakKeyDictionary[Connector, dict[Path, tuple[Stamp, Outcome]]] = weakref.WeakKeyDictionary()
_LOCK = threading.Lock()  # the proxy plans on worker threads


def _stamp(directory: Path) -> Stamp:
    try:
        return (directory / MANIFEST_NAME).stat().st_mtime_ns, (directory / WEIGHTS_NAME).stat().st_mtime_ns
    except OSError as exc:
        raise ModelLoadError(f"no model at {directory}: {exc.strerror}: {exc.filename}") from None


def featurizer_of(directory: Path, connector: Connector) -> Featurizer:
    """The featurizer the model at `directory` would see on this database (its manifest's settings, the live schema).

    Built exactly as `rlqopt train` builds the training one, so a match means the same attribute universe.
    """
    manifest = read_manifest(directory)
    try:
        settings = featurizer_config(manifest["featurizer"])
    except (KeyError, TypeError, ValueError) as exc:
        raise ModelLoadError(f"{directory / MANIFEST_NAME} has no usable featurizer settings: {exc!r}") from None
    try:
        # The serving estimator's catalog, as training read it: the engine's statistics, never a scan.
        schema = Schema.from_catalog(connector.tables(), default_estimator(connector).catalog)
    except ValueError as exc:  # e.g. an empty database: nothing to match the model's schema against
        raise ModelLoadError(f"cannot read the schema to load the model at {directory} against: {exc}") from None
    return Featurizer(schema, **settings)


def load_planner(directory: Path, connector: Connector) -> LearnedPlanner:
    """The model at `directory` as a planner for `connector`'s database; `planner.enumerator()` goes to plan_query."""
    return load_served(directory, connector).planner


def load_served(directory: Path, connector: Connector) -> ServedModel:
    """The model at `directory` for `connector`'s database: planner, cardinality correction and arm model.

    Raises rl.ModelLoadError (its subclass SchemaMismatchError when the database's schema is not the one the
    model was trained on, naming the fields that differ). A refusal is remembered like a load, until the files
    change: a proxy in front of a database the model does not fit asks on every statement, and must not re-read
    the catalog each time. (A schema change in the database itself is therefore seen after a restart.)
    """
    path = directory.resolve()
    stamp = _stamp(path)
    with _LOCK:
        hit = _LOADED.get(connector, {}).get(path)
    if hit is None or hit[0] != stamp:
        hit = stamp, _load(path, connector)
        with _LOCK:
            _LOADED.setdefault(connector, {})[path] = hit
    if isinstance(hit[1], ModelLoadError):
        raise hit[1].with_traceback(None)  # the same refusal each time, not one growing traceback
    return hit[1]


def _load(path: Path, connector: Connector) -> Outcome:
    try:
        model = TrainedModel.load(path, featurizer_of(path, connector))
    except ModelLoadError as exc:
        return exc
    except (KeyError, TypeError, ValueError, RuntimeError, EOFError) as exc:  # files of the wrong shape
        return ModelLoadError(f"model at {path} is corrupt: {type(exc).__name__}: {exc}")
    return ServedModel(LearnedPlanner(model.learned), model.correction, model.arms)
