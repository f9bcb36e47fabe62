"""Which function runs each job kind, bound to the worker's data connector."""

from __future__ import annotations

from functools import partial

from rlqopt.connectors.base import Connector
from rlqopt.connectors.settings import Settings
from rlqopt.server.jobs.cleaning_job import run_cleaning
from rlqopt.server.jobs.store import JobStore
from rlqopt.server.jobs.training_job import run_training
from rlqopt.server.jobs.worker import Handler


def build_handlers(connector: Connector, store: JobStore, settings: Settings) -> dict[str, Handler]:
    return {
        "cleaning": partial(run_cleaning, connector=connector),
        "training": partial(run_training, store=store, settings=settings, connector=connector),
    }
