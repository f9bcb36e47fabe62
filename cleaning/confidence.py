"""Soft constraints: how far the data supports each functional dependency the user gave.

A published rule can be false, and a false FD obeyed rewrites good cells. The data tells the two apart by
the shape of its violations. A rule that holds, with errors, has groups in which one right-hand value is
a clear majority and the others are sparse deviations; a rule that does not hold has groups split
between values.

The estimate is a two-component mixture over the FD's left-hand-side groups of two or more present rows
(a group of one shows nothing), in terms of one event per group: it *shows a majority* when one value
holds more than half of its cells.

* In a group where the rule holds, its true value keeps the majority unless errors break it: with the
  rule's error rate ε (the share of minority cells in the groups that show a majority: the sparse
  deviations), that happens with probability h_g = P(Bin(n_g, 1 - ε) > n_g / 2).
* In a group where it does not, the cells are drawn independently of the group from the column's value
  frequencies q, and show a majority by chance with probability p_g. That is exact: at most one value
  can hold a strict majority, so the binomial tails P(Bin(n_g, q_v) > n_g / 2) of the values add.

The share π of holding groups is the maximum a posteriori of Σ_g log(π P(event_g | holds) + (1 - π)
P(event_g | not)) with a Beta(2, 1) prior: a rule the user wrote is taken to hold until its groups say
otherwise, so a table with nothing to tell leaves it at 1. π is the confidence ("holds on 61% of its
groups"). Each group counts by how well it tells the two apart: a group of rows that all hold the
column's most common value (which chance would give) counts for little, and a balanced split, which a
true value with sparse errors would rarely show, counts against.

Why not a plain count of the groups with a clear majority: chance makes them. When the right-hand column
has few values, a false rule's small groups agree by accident. Why not correct that count for chance
alone (Cohen's kappa): when the right-hand column has one common value, chance gives a majority almost
everywhere, nothing is left "beyond chance", and a true rule with a few broken pairs would read as
false; the mixture instead weighs those pairs against the rate at which errors break a true rule's groups.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy.stats import binom

from rlqopt.cleaning.quality.base import QualityFunction
from rlqopt.cleaning.quality.denial import fd_of

_BISECTIONS = 60


@dataclass(frozen=True)
class Support:
    """How far the data supports one FD."""

    share: float  # the estimated share of its groups in which it holds: the confidence
    groups: int  # groups with two or more present rows: the evidence
    majority: float  # the share of those groups in which one value holds a strict majority
    chance: float  # the share that would, were the right-hand values independent of the groups
    error_rate: float  # the share of minority cells in the groups that show a majority


@dataclass(frozen=True)
class RuleConfidence:
    """One FD of the spec, its support, and what the search makes of it."""

    rule: str
    where: str
    support: Support
    soft: bool  # its share is below the spec's `confidence.soft_below`: its weight is scaled by the share
    dropped: bool  # below `confidence.drop_below`: it is left out of the quality function and drives no repairs

    def message(self) -> str:
        text = f"rule {self.rule} holds on {self.support.share:.0%} of its groups: treated as soft"
        return text + (" (it drives no repairs)" if self.dropped else "")


def _map_share(holds: np.ndarray, free: np.ndarray) -> float:
    """The MAP of π given each group's likelihood of its event under either model: the log posterior
    Σ log(π·holds + (1 - π)·free) + log π is concave in π, so bisect its slope."""

    def slope(pi: float) -> float:
        return float(np.sum((holds - free) / np.maximum(pi * holds + (1 - pi) * free, 1e-300)) + 1.0 / pi)

    if slope(1.0) >= 0:
        return 1.0
    low, high = 0.0, 1.0
    for _ in range(_BISECTIONS):
        mid = (low + high) / 2
        low, high = (mid, high) if slope(mid) > 0 else (low, mid)
    return (low + high) / 2


def _error_rate(size: np.ndarray, top: np.ndarray) -> float:
    """The share of minority cells in the groups (of two or more rows) that show a majority; half a wrong
    cell in the table when none is seen."""
    shows = 2 * top > size
    minority = float((size - top)[shows].sum()) / max(float(size[shows].sum()), 1.0)
    return max(0.5 / float(size.sum()), minority)


def estimate_support(key: np.ndarray, value: np.ndarray, count: np.ndarray) -> Support:
    """The support of an FD from its (group, right-hand value, rows) triples: integer group and value codes,
    one entry per distinct pair (`FunctionalDependency.groups`)."""
    key, value, count = (np.asarray(a, dtype=np.int64) for a in (key, value, count))
    size = np.bincount(key, weights=count).astype(np.int64)
    if not (size >= 2).any():
        return Support(1.0, 0, 0.0, 0.0, 0.0)
    q = np.bincount(value, weights=count)
    q = q[q > 0] / count.sum()
    top = np.zeros(len(size), dtype=np.int64)
    np.maximum.at(top, key, count)
    informative = size >= 2
    size, top = size[informative], top[informative]
    sizes, which = np.unique(size, return_inverse=True)
    chance = np.clip(binom.sf(sizes[:, None] // 2, sizes[:, None], q[None, :]).sum(axis=1), 0.0, 1.0)[which]
    shows = 2 * top > size
    error = _error_rate(size, top)
    kept = binom.sf(size // 2, size, 1.0 - error)
    share = _map_share(np.where(shows, kept, 1.0 - kept), np.where(shows, chance, 1.0 - chance))
    return Support(share, len(size), float(shows.mean()), float(chance.mean()), error)


def undecided(size: np.ndarray, top: np.ndarray, runner: np.ndarray, significance: float = 0.05) -> np.ndarray:
    """Which groups of one FD do not say which value is true: their runner-up value is held by more rows than
    the rule's scattered errors would put there, so the group holds two populations (a systematic error, or
    keys that are themselves wrong) and its majority is not evidence of the truth.

    Per group of `size` present rows whose most common value has `top` of them and the next `runner`, the
    runner-up is tested against Bin(size, ε), ε being the rule's error rate (the share of minority cells in
    the groups that show a majority, as in `estimate_support`): even if every error of the group landed on
    one value it would rarely reach `runner`. The test is one-sided at `significance` over the groups of
    two or more rows (Bonferroni), so on a table whose errors are scattered almost no group is undecided.
    Abstaining on such a group costs recall, and guessing in it costs precision at the same rate."""
    size, top, runner = (np.asarray(a, dtype=np.int64) for a in (size, top, runner))
    informative = size >= 2
    out = np.zeros(len(size), dtype=bool)
    if not informative.any():
        return out
    error = _error_rate(size[informative], top[informative])
    tail = binom.sf(runner - 1, size, error)  # P(Bin(size, ε) >= runner)
    return informative & (runner > 0) & (tail < significance / int(informative.sum()))


def rule_confidence(
    where: str, quality: QualityFunction, df: pd.DataFrame, soft_below: float, drop_below: float
) -> RuleConfidence | None:
    """The confidence of a constraint that is an FD (in either spelling); None for any other kind."""
    fd = fd_of(quality)
    if fd is None:
        return None
    groups = fd.groups(df)
    support = estimate_support(groups.pair_key, groups.pair_value, groups.pair_count)
    return RuleConfidence(quality.name, where, support, support.share < soft_below, support.share < drop_below)
