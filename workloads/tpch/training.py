"""Seeded sets of generated TPC-H queries for the learned join optimizer, shared by `rlqopt train` and the bench.

Training and held-out queries come from different seeds, so held-out queries always carry fresh substitution
parameters; the template folds additionally hold out join graphs. (Which templates have joins to order is the
optimizer's business: the pipeline skips a query whose largest block has a single relation.)
"""

from __future__ import annotations

from collections.abc import Sequence

from rlqopt.workloads.tpch.queries import TpchQuery, generate_queries

TRAIN_SEED = 0
TEST_SEED = 1
TRAIN_PER_TEMPLATE = 6
TEST_PER_TEMPLATE = 2


def named_queries(
    templates: Sequence[int], per_template: int, seed: int, sf: float, prefix: str
) -> dict[str, TpchQuery]:
    """``per_template`` generated queries of each template, named ``<prefix>-q<template>-<k>``.

    The names are how the trainer, the bench and a model's metrics refer to a query, so they are made in one place.
    """
    out: dict[str, TpchQuery] = {}
    seen: dict[int, int] = {}
    for q in generate_queries(per_template * len(templates), seed, sf=sf, templates_used=tuple(templates)):
        k = seen[q.template] = seen.get(q.template, -1) + 1
        out[f"{prefix}-q{q.template:02d}-{k}"] = q
    return out


def template_folds(templates: Sequence[int], folds: int) -> list[list[int]]:
    """``folds`` disjoint, interleaved groups of templates (every fold mixes small and large join graphs)."""
    if folds < 2:
        raise ValueError(f"template folds must be >= 2, got {folds}")
    return [list(templates[k::folds]) for k in range(folds)]
