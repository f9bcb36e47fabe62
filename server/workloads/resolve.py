"""A workload name to the `Workload` the training pipeline takes: a benchmark's, or one from the workload store.

The benchmarks are harness code (`workloads`), imported here lazily and only for their names, so the
server depends on them only when a user asks to train on one. Any other name is a stored workload.
"""

from __future__ import annotations

from rlqopt.optimizer.templates import template_id
from rlqopt.optimizer.training.workload import Split, Workload
from rlqopt.server.workloads.store import WorkloadStore

BUILTIN = ("job", "tpch")


class UnknownWorkloadError(LookupError):
    """No benchmark and no stored workload has that name."""


def job_workload() -> Workload:
    """The 113 JOB queries with the committed random 90/23 split and 4 CV folds (each query its own template)."""
    from rlqopt.workloads.job.queries import load_queries
    from rlqopt.workloads.job.splits import standard_folds, standard_split

    random_split = standard_split()
    return Workload(
        "job", "postgres", load_queries(),
        predefined={
            "random": (Split(tuple(random_split.train), tuple(random_split.test)),),
            "cv": tuple(Split(tuple(f.train), tuple(f.test)) for f in standard_folds()),
        },
    )  # fmt: skip


def tpch_workload(sf: float, folds: int = 4, *, train_per_template: int | None = None,
                  test_per_template: int | None = None) -> Workload:  # fmt: skip
    """Generated TPC-H queries: random holds out fresh parameters of every template, cv whole templates."""
    from rlqopt.workloads.tpch.queries import TEMPLATE_IDS
    from rlqopt.workloads.tpch.training import (
        TEST_PER_TEMPLATE,
        TEST_SEED,
        TRAIN_PER_TEMPLATE,
        TRAIN_SEED,
        named_queries,
        template_folds,
    )

    trained = named_queries(TEMPLATE_IDS, train_per_template or TRAIN_PER_TEMPLATE, TRAIN_SEED, sf, "train")
    tested = named_queries(TEMPLATE_IDS, test_per_template or TEST_PER_TEMPLATE, TEST_SEED, sf, "test")
    every = trained | tested
    template = {name: f"q{q.template:02d}" for name, q in every.items()}
    cv = []
    for fold in template_folds(list(TEMPLATE_IDS), folds):
        held = {f"q{t:02d}" for t in fold}
        cv.append(Split(tuple(n for n in trained if template[n] not in held),
                        tuple(n for n in tested if template[n] in held)))  # fmt: skip
    return Workload(
        "tpch", "postgres", {name: q.sql for name, q in every.items()}, template,
        predefined={"random": (Split(tuple(trained), tuple(tested)),), "cv": tuple(cv)},
    )  # fmt: skip


def resolve_workload(name: str, store: WorkloadStore | None, *, sf: float = 0.01) -> Workload:
    """The workload called `name`: job, tpch (its parameters drawn for scale factor `sf`), or a stored one."""
    if name == "job":
        return job_workload()
    if name == "tpch":
        return tpch_workload(sf)
    record = store.get(name) if store is not None else None
    if record is None:
        known = ", ".join(BUILTIN) + (" or a workload from `rlqopt workload list`" if store else "")
        raise UnknownWorkloadError(f"unknown workload {name!r}; expected {known}")
    queries = store.queries(name) if store is not None else []
    return Workload(
        record.name, record.dialect, {q.name: q.sql for q in queries},
        {q.name: q.template or template_id(q.sql) for q in queries}, schema_fingerprint=record.schema_fingerprint,
    )  # fmt: skip
