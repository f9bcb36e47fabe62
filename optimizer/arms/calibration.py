"""How far to trust the arm model on a query it has never seen, measured on the queries its members never saw.

The ensemble's members are each fitted on a bootstrap resample of the training queries (`model.fit_arms`), so
every query some member left out has an out-of-bag prediction for each of its arms: the mean of those members
only, as in the jackknife+-after-bootstrap. The networks learn their own tuples by heart, so the fit's error
says nothing about an unseen query; these predictions do.

Two figures come from them:

- `residual_bound`: the ``1 - risk`` quantile of how much slower than predicted an arm ran (log-latency), the
  width the serving guard gives the model's prediction as its prior.
- `acceptance`: the threshold below which a predicted log-ratio replaces native. It is the decision itself
  replayed on the out-of-bag queries: per query, the arm predicted fastest, served when below the threshold.
  The threshold kept is the one whose replay saves the most while at most a ``risk`` share of the queries it
  changes ran more than the margin slower than native (counted conformal style, (bad + 1) / (changed + 1), so
  a rule proven on fewer than 1 / risk - 1 queries is never accepted), and never above ``log(1 - margin)``.
  Where no threshold qualifies it is minus infinity: native stays.
"""

from __future__ import annotations

import math

import numpy as np


def out_of_bag(each: np.ndarray, in_bag: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Which tuples some member left out ([tuples] bool) and their out-of-bag predictions (for those tuples).

    `each` and `in_bag` are [members, tuples]: every member's prediction, and whether its resample held the
    tuple's query.
    """
    out = ~in_bag
    seen = np.asarray(out.any(axis=0), dtype=bool)
    return seen, (each * out).sum(axis=0)[seen] / np.maximum(out.sum(axis=0)[seen], 1)


def residual_bound(predicted: np.ndarray, y: np.ndarray, group: np.ndarray, risk: float) -> float:
    """The ``1 - risk`` quantile of (target - prediction): with n queries the ceil((n + 1)(1 - risk))-th of n
    (as a share of the tuples), infinite when that is past n. Queries are counted, not tuples, so a query with
    many arms does not make the quantile look better supported than it is."""
    queries = len(np.unique(group))
    rank = math.ceil((queries + 1) * (1.0 - risk))
    if queries == 0 or rank > queries:
        return math.inf
    residuals = np.sort(y - predicted)
    at = min(len(residuals), math.ceil(rank / queries * len(residuals))) - 1  # the smallest with that share at or below
    return float(residuals[at])


def acceptance(predicted: np.ndarray, y: np.ndarray, group: np.ndarray, *, risk: float, margin: float) -> float:
    """The threshold on a predicted log(latency / native) below which the arm predicted fastest is served (see
    the module docstring); minus infinity when none qualifies."""
    cap = math.log(1.0 - margin)
    best: list[tuple[float, float]] = []  # per query: the fastest prediction, and what that arm measured
    for g in np.unique(group):
        rows = np.flatnonzero(group == g)
        pick = rows[np.argmin(predicted[rows])]
        best.append((float(predicted[pick]), float(y[pick])))
    best.sort()
    accept, gained, bad, saved = -math.inf, 0.0, 0, 0.0
    for k, (guess, measured) in enumerate(best, start=1):
        if guess >= cap:
            break
        bad += measured > -cap
        saved += 1.0 - math.exp(measured)
        if (bad + 1) / (k + 1) <= risk and saved > gained:
            following = best[k][0] if k < len(best) else cap
            accept, gained = min(cap, (guess + following) / 2), saved
    return accept
