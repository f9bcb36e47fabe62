"""What the pipeline trains on: a workload's queries, and how they split into trained and held-out ones.

Any workload is a set of named SQL statements with a template each (optimizer.templates): a user's imported
or captured queries, or a benchmark's. Held-out queries are whole templates, so a model is judged on query
shapes it never saw, not on fresh literals of trained ones. A benchmark with published splits (JOB's
committed 90/23 split and 4 folds, TPC-H's separately drawn parameters) brings them as `predefined` splits.
"""

from __future__ import annotations

import random
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

SplitKind = Literal["none", "random", "cv"]
SPLITS: tuple[SplitKind, ...] = ("none", "random", "cv")
CV_FOLDS = 4
RANDOM_TEST_SHARE = 0.2


class SplitError(ValueError):
    """A split cannot be made: an unknown kind, a fold out of range, too few templates to hold any out."""


@dataclass(frozen=True)
class Split:
    train: tuple[str, ...]
    test: tuple[str, ...]


@dataclass(frozen=True)
class Workload:
    """Named queries in one dialect; `templates` groups them (a query is its own template unless told otherwise)."""

    name: str
    dialect: str
    queries: Mapping[str, str]
    templates: Mapping[str, str] = field(default_factory=dict)
    predefined: Mapping[str, tuple[Split, ...]] = field(default_factory=dict)  # split kind -> one split per fold
    schema_fingerprint: str | None = None  # of the database the workload was taken on, when known

    def template(self, query: str) -> str:
        return self.templates.get(query, query)

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "dialect": self.dialect,
            "queries": dict(self.queries),
            "templates": dict(self.templates),
            "predefined": {k: [[list(s.train), list(s.test)] for s in v] for k, v in self.predefined.items()},
            "schema_fingerprint": self.schema_fingerprint,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Workload:
        predefined = {
            k: tuple(Split(tuple(train), tuple(test)) for train, test in v) for k, v in data["predefined"].items()
        }
        return cls(
            data["name"], data["dialect"], dict(data["queries"]), dict(data["templates"]), predefined,
            data.get("schema_fingerprint"),
        )  # fmt: skip


def split_workload(workload: Workload, kind: str, fold: int = 0, seed: int = 0) -> Split:
    """The trained and held-out queries of `kind`: none (all trained), random (a share of templates held out)
    or cv (one of CV_FOLDS folds of templates held out); a predefined split of that kind wins."""
    if kind not in SPLITS:
        raise SplitError(f"split must be one of {', '.join(SPLITS)}, got {kind!r}")
    names = list(workload.queries)
    if kind == "none":
        return Split(tuple(names), ())
    predefined = workload.predefined.get(kind)
    if predefined is not None:
        if not 0 <= fold < len(predefined):
            raise SplitError(f"fold must lie in 0..{len(predefined) - 1}, got {fold}")
        return predefined[fold] if kind == "cv" else predefined[0]
    templates = sorted({workload.template(n) for n in names})
    folds = CV_FOLDS if kind == "cv" else max(2, round(1 / RANDOM_TEST_SHARE))
    if len(templates) < 2:
        raise SplitError(f"workload {workload.name!r} has {len(templates)} template(s): nothing to hold out "
                         "(use --split none)")  # fmt: skip
    if kind == "cv" and not 0 <= fold < CV_FOLDS:
        raise SplitError(f"fold must lie in 0..{CV_FOLDS - 1}, got {fold}")
    random.Random(seed).shuffle(templates)
    held = set(templates[(fold if kind == "cv" else 0) :: folds])
    return Split(
        tuple(n for n in names if workload.template(n) not in held),
        tuple(n for n in names if workload.template(n) in held),
    )
