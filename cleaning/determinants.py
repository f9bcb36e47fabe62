"""Errors in an FD's left-hand side: rows that belong to another group than the one their key names.

A wrong key value spreads when it is treated like any other cell: the row
joins (or forms) the wrong group, and repairing the right-hand side to that
group's values overwrites the row's correct values. The row itself says where
it belongs: its values over every FD sharing that left-hand side are another
group's. So the key is repaired instead, when

- the row's key differs from the other group's in one column, by a near value
  (normalised edit similarity at least `min_similarity`: a typo or a rare
  variant, not an arbitrary other entity);
- every present right-hand value of the row is that group's majority, and the
  group's agreement with the row outweighs the row's own group's (the row left
  out of both);
- the agreement is unlikely by chance: the product of the values' column
  shares, times the number of near groups looked at (a Bonferroni bound), is
  below `significance`. A right-hand side of common values proves nothing.

Majorities are votes weighted by each row's reliability, estimated from its
agreement with its groups over all the FDs (a one-parameter truth discovery):
a row that disagrees with its groups elsewhere counts less as a witness.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from rlqopt.cleaning.expr import missing, plain
from rlqopt.cleaning.quality.fd import FunctionalDependency
from rlqopt.cleaning.textdist import similarity
from rlqopt.cleaning.transformations import ConditionalAssign


@dataclass(frozen=True)
class LhsRepairs:
    """The left-hand-side repairs found for the FDs that share `lhs`, over right-hand sides `rhs`."""

    lhs: tuple[str, ...]
    rhs: tuple[str, ...]
    repairs: tuple[ConditionalAssign, ...]


@dataclass(frozen=True)
class _Votes:
    """One FD's reliability-weighted votes, per row: the weight of the row's own value in its group with the
    row left out, and per group its majority value and that value's weight."""

    keys: np.ndarray  # per row, its group (-1: an attribute missing)
    values: np.ndarray  # per row, its right-hand value's code (-1: missing)
    majority: np.ndarray  # per group
    support: np.ndarray  # per row: weight of its value in its own group, itself left out
    width: int  # a (group, value) pair is coded group * width + value
    pairs: dict[int, float]  # the weight voting for each (group, value) pair present

    def weight_for(self, group: int, value: int) -> float:
        return self.pairs.get(group * self.width + value, 0.0)


def _codes(df: pd.DataFrame, cols: Sequence[str]) -> np.ndarray:
    """Per row, its combination of values in `cols` as an integer; -1 where any of them is missing."""
    known = np.ones(len(df), dtype=bool)
    for c in cols:
        known &= ~missing(df[c])
    out = np.full(len(df), -1, dtype=np.int64)
    if known.any():
        out[known], _ = pd.factorize(pd.MultiIndex.from_frame(df.loc[known, list(cols)]))
    return out


def _votes(keys: np.ndarray, values: np.ndarray, weight: np.ndarray) -> _Votes:
    both = (keys >= 0) & (values >= 0)
    n_keys = int(keys.max()) + 1 if len(keys) else 0
    majority = np.full(n_keys, -1, dtype=np.int64)
    support = np.zeros(len(keys))
    width = int(values.max()) + 2 if len(values) else 1
    pairs: dict[int, float] = {}
    if both.any():
        pair = np.where(both, keys * width + values, -1)
        uniq, inverse = np.unique(pair[both], return_inverse=True)
        total = np.bincount(inverse, weights=weight[both])
        support[both] = total[inverse] - weight[both]
        order = np.lexsort((-total, uniq // width))  # per group, the heaviest value first (ties: smaller code)
        first = np.r_[True, np.diff(uniq[order] // width) != 0]
        majority[uniq[order][first] // width] = uniq[order][first] % width
        pairs = dict(zip(uniq.tolist(), total.tolist(), strict=True))
    return _Votes(keys, values, majority, support, width, pairs)


def reliability(df: pd.DataFrame, fds: Sequence[FunctionalDependency], iterations: int = 3) -> np.ndarray:
    """Each row's share of agreement with its groups' weighted majorities over `fds`, Laplace-smoothed
    (``(agree + 1) / (checked + 2)``: a row no rule checks is neither trusted nor distrusted)."""
    weight = np.ones(len(df))
    coded = [(_codes(df, fd.lhs), _codes(df, (fd.rhs,))) for fd in fds]
    for _ in range(iterations):
        agree = np.zeros(len(df))
        checked = np.zeros(len(df))
        for keys, values in coded:
            v = _votes(keys, values, weight)
            sized = (keys >= 0) & (values >= 0) & (np.bincount(keys[keys >= 0], minlength=len(v.majority))[keys] > 1)
            checked += sized
            agree += sized & (v.majority[keys] == values)
        weight = (agree + 1) / (checked + 2)
    return weight


def lhs_repairs(
    df: pd.DataFrame,
    fds: Sequence[FunctionalDependency],
    min_similarity: float = 0.5,
    significance: float = 0.05,
) -> list[LhsRepairs]:
    """Per left-hand side shared by some of `fds`, the rows to move to the group they fit, as conditional
    assignments on the key column keyed by the row's key and right-hand values (so they compile to SQL)."""
    weight = reliability(df, fds)
    by_lhs: dict[tuple[str, ...], list[str]] = {}
    for fd in fds:
        by_lhs.setdefault(fd.lhs, []).append(fd.rhs)
    out = []
    for lhs, rhs_list in by_lhs.items():
        rhs = tuple(dict.fromkeys(rhs_list))
        repairs = _repairs_for(df, lhs, rhs, weight, min_similarity, significance)
        if repairs:
            out.append(LhsRepairs(lhs, rhs, tuple(repairs)))
    return out


def _repairs_for(
    df: pd.DataFrame,
    lhs: tuple[str, ...],
    rhs: tuple[str, ...],
    weight: np.ndarray,
    min_similarity: float,
    significance: float,
) -> list[ConditionalAssign]:
    keys = _codes(df, lhs)
    if not (keys >= 0).any():
        return []
    n_keys = int(keys.max()) + 1
    known = np.flatnonzero(keys >= 0)
    first_row = known[np.unique(keys[known], return_index=True)[1]]
    key_values = [tuple(plain(df[c].iat[int(r)]) for c in lhs) for r in first_row]
    sizes = np.bincount(keys[keys >= 0], minlength=n_keys)
    votes, shares = [], []
    for b in rhs:
        values = _codes(df, (b,))
        votes.append(_votes(keys, values, weight))
        counts = np.bincount(values[values >= 0], minlength=int(values.max()) + 1)
        shares.append(counts / max(int((values >= 0).sum()), 1))
    by_majority = [
        {int(val): set(np.flatnonzero(v.majority == val).tolist()) for val in np.unique(v.majority[v.majority >= 0])}
        for v in votes
    ]
    found: dict[ConditionalAssign, None] = {}
    nearby: dict[int, dict[int, int]] = {}
    for row in np.flatnonzero(keys >= 0):
        own = int(keys[row])
        present = [i for i, v in enumerate(votes) if v.values[row] >= 0]
        if not present:
            continue
        fits: set[int] | None = None
        for i in present:
            holders = by_majority[i].get(int(votes[i].values[row]), set())
            fits = holders if fits is None else fits & holders
        targets = [k for k in (fits or set()) if k != own and sizes[k] > 1]
        if not targets:
            continue
        if own not in nearby:
            nearby[own] = _near(key_values, own, min_similarity)
        near = nearby[own]
        targets = [k for k in targets if k in near]
        if not targets:
            continue
        chance = float(np.prod([shares[i][int(votes[i].values[row])] for i in present])) * len(near)
        if chance >= significance:
            continue
        own_support = sum(float(votes[i].support[row]) for i in present)
        mine = [(i, int(votes[i].values[row])) for i in present]
        ranked = sorted(
            ((sum(votes[i].weight_for(k, v) for i, v in mine), k) for k in targets),
            reverse=True,
        )
        best_weight, best = ranked[0]
        if best_weight <= own_support or (len(ranked) > 1 and ranked[1][0] == best_weight):
            continue
        column = lhs[near[best]]
        when = (
            *zip(lhs, key_values[own], strict=True),
            *((rhs[i], plain(df[rhs[i]].iat[int(row)])) for i in present),
        )
        found[ConditionalAssign(tuple(when), column, key_values[best][lhs.index(column)])] = None
    return list(found)


def _near(key_values: Sequence[tuple[object, ...]], own: int, min_similarity: float) -> dict[int, int]:
    """The groups whose key differs from group `own`'s in exactly one column, by a near value, each with the
    position of that column in the key: the hypotheses a row of `own` is tested against."""
    mine = key_values[own]
    out: dict[int, int] = {}
    for k, other in enumerate(key_values):
        if k == own:
            continue
        differ = [i for i, (a, b) in enumerate(zip(mine, other, strict=True)) if a != b]
        if len(differ) == 1 and similarity(mine[differ[0]], other[differ[0]]) >= min_similarity:
            out[k] = differ[0]
    return out
