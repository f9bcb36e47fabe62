"""Calibration from a label budget (`cleaning.labels`): the few labelled tuples judge each candidate source.

Labels do not train a model here; they check, on the labelled cells, the repairs each source would make
on the table as given, and set what the data alone left to a default:

* **a rule** (an FD, or an FD-shaped DC): a labelled cell it would repair is one whose right-hand value is
  not its group's reliability-weighted majority. The repair is right when the label is that majority. A
  rule whose repairs on the labels are wrong more often than right is left out of the quality function,
  whatever its estimated confidence (`cleaning.confidence`), and the user is told; but only when the
  labels support it: with a uniform prior on the share of the rule's repairs that are right, the
  posterior chance that the share is at least a half must be below `DROP_LEVEL` (one wrong repair in one
  labelled cell is no evidence: it takes 3 of 3 wrong, 5 of 6, 6 of 8, 8 of 11).
* **the value model** (`cleaning.valuemodel`): its two thresholds, posterior and similarity, are chosen on
  a small grid to maximise (right repairs - wrong ones) on the labelled cells; a setting that repairs no
  labelled cell scores 0, so labels that find only wrong repairs raise the thresholds until none is made,
  and labels that find right ones beyond the default lower them. Ties keep the setting nearest the
  spec's (or the default, when the spec does not ask for the model: labels can turn it on).

A change that leaves a labelled cell wrong counts as wrong: precision counts it as a false change.

These verdicts judge each source on its own, and the search then combines them: a rule whose lone group
repair is wrong can still be the one that fixes other cells once the other rules hold. So the calibrated
program is kept only where it is better on the labelled cells than the program searched without the labels
(`labelled_net`, `cleaning.run`): labels never make the labelled cells worse.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from math import comb

import numpy as np
import pandas as pd

from rlqopt.cleaning.labels import as_text
from rlqopt.cleaning.quality.fd import FunctionalDependency
from rlqopt.cleaning.valuemodel import Suspect, chosen

POSTERIORS = (0.5, 0.9, 0.99, 0.999, 0.9999, 1.0)  # 1.0 and above: (almost) nothing is repaired
SIMILARITIES = (0.0, 0.3, 0.5, 0.7)
DROP_LEVEL = 0.1  # a rule is dropped when P(its repairs are right at least half the time | labels) is below this


def right_at_least_half(right: int, wrong: int) -> float:
    """P(share >= 1/2) for share ~ Beta(1 + right, 1 + wrong): the uniform prior's posterior, which for whole
    counts is P(Binomial(right + wrong + 1, 1/2) <= right)."""
    n = right + wrong + 1
    return sum(comb(n, k) for k in range(right + 1)) / 2**n


@dataclass(frozen=True)
class RuleVerdict:
    where: str
    name: str
    right: int
    wrong: int

    @property
    def dropped(self) -> bool:
        return self.wrong > self.right and right_at_least_half(self.right, self.wrong) < DROP_LEVEL

    def message(self) -> str:
        judged = self.right + self.wrong
        verdict = "dropped" if self.dropped else "kept" if self.wrong <= self.right else "kept (too few to drop it)"
        return f"labels: rule {self.name}'s repairs are right in {self.right} of {judged} labelled cells: {verdict}"


def rule_verdict(
    where: str, fd: FunctionalDependency, df: pd.DataFrame, cells: dict[tuple[int, str], str], weight: np.ndarray
) -> RuleVerdict:
    """How the rule's group repairs fare on the labelled cells of its right-hand column."""
    g = fd.groups(df)
    right = wrong = 0
    labelled = [r for (r, c) in cells if c == fd.rhs]
    if len(g.rows) and labelled:
        position = {int(r): i for i, r in enumerate(g.rows)}
        values = df[fd.rhs].to_numpy()[g.rows]
        codes, uniques = pd.factorize(values)
        votes = np.zeros((int(g.keys.max()) + 1, len(uniques)))
        np.add.at(votes, (g.keys, codes), weight[g.rows])
        majority = votes.argmax(axis=1)
        for r in labelled:
            i = position.get(r)
            if i is None or any(as_text(df[c].iat[r]) != cells.get((r, c), as_text(df[c].iat[r])) for c in fd.lhs):
                continue  # missing here, or its left-hand side is the error: the rule's repair does not apply
            proposed = majority[g.keys[i]]
            if proposed == codes[i]:
                continue
            if as_text(uniques[proposed]) == cells[r, fd.rhs]:
                right += 1
            else:
                wrong += 1
    return RuleVerdict(where, fd.name, right, wrong)


def _net(found: Sequence[Suspect], cells: dict[tuple[int, str], str]) -> int:
    judged = [(s, cells[s.row, s.attr]) for s in found if (s.row, s.attr) in cells]
    return sum(1 if as_text(s.new) == label else -1 for s, label in judged)


def value_thresholds(
    found: Sequence[Suspect], cells: dict[tuple[int, str], str], start: tuple[float, float]
) -> tuple[float, float, int]:
    """(min_posterior, min_similarity, net) maximising the net right repairs on the labels, nearest `start`."""
    grid = [(p, s) for p in POSTERIORS for s in SIMILARITIES]

    def distance(setting: tuple[float, float]) -> float:
        return abs(np.log1p(-min(setting[0], 0.99999)) - np.log1p(-min(start[0], 0.99999))) + abs(setting[1] - start[1])

    scored = [(_net(chosen(found, p, s), cells), -distance((p, s)), p, s) for p, s in [start, *grid]]
    net, _, p, s = max(scored)
    return p, s, net


def labelled_net(df: pd.DataFrame, cleaned: pd.DataFrame, cells: dict[tuple[int, str], str]) -> tuple[int, int]:
    """(right, wrong): the labelled cells `cleaned` changes from `df` to their label, and to anything else."""
    right = wrong = 0
    for (r, c), label in cells.items():
        new = as_text(cleaned[c].iat[r])
        if new != as_text(df[c].iat[r]):
            if new == label:
                right += 1
            else:
                wrong += 1
    return right, wrong
