"""How far to trust the arm model on a query it has never seen, measured on the queries its members never saw.

The ensemble's members are each fitted on a bootstrap resample of the training queries (`model.fit_arms`), so
every query some member left out has an out-of-bag prediction for each of its arms: the mean of those members
only, as in the jackknife+-after-bootstrap. The networks learn their own tuples by heart, so the fit's error
says nothing about an unseen query; these predictions do.

From them comes `residual_bound`: the ``1 - risk`` quantile of how much slower than predicted an arm ran
(log-latency). `training.execution.choose` adds it to a prediction, so a variant replaces native only where
even an arm that ran that much slower than predicted would still be faster, and the serving guard gives the
model's prediction a prior that wide. With too few out-of-bag queries for the quantile it is infinite, and
native stays: a model trained on a handful of queries proposes nothing.

The quantile holds for an arm taken at random, not for the one `choose` picks: the arm predicted fastest of
a dozen is more likely one the model underestimated. And a timed-out arm's target is its limit, a lower
bound, so its residual may be smaller than the truth. Both make the bound a little optimistic for the choice
it guards, which is why the held-out comparison and the serving guard still measure every choice.
"""

from __future__ import annotations

import math

import numpy as np


def out_of_bag(each: np.ndarray, in_bag: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Which tuples some member left out ([tuples] bool) and their out-of-bag predictions (for those tuples).

    `each` and `in_bag` are [members, tuples]: every member's prediction, and whether its resample held the
    tuple's query (an in-bag member's prediction is left out even where it is not finite).
    """
    out = ~in_bag
    seen = np.asarray(out.any(axis=0))
    return seen, np.where(out, each, 0.0).sum(axis=0)[seen] / out.sum(axis=0)[seen]


def residual_bound(predicted: np.ndarray, y: np.ndarray, group: np.ndarray, risk: float) -> float:
    """The ``1 - risk`` quantile of (target - prediction): with n queries, the smallest residual with a share
    ceil((n + 1)(1 - risk)) / n of the tuples' residuals at or below it, infinite when that share is past 1 (or
    a residual is not finite). Queries are counted, not tuples, so a query with many arms does not make the
    quantile look better supported than it is."""
    queries = len(np.unique(group))
    rank = math.ceil((queries + 1) * (1.0 - risk))
    residuals = np.sort(y - predicted)
    if queries == 0 or rank > queries or not np.isfinite(residuals).all():
        return math.inf
    at = -(-rank * len(residuals) // queries) - 1  # ceil(rank / queries * tuples) - 1, in integers
    return float(residuals[at])
