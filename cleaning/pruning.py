"""Pruning the candidate set: static rules over the program text, and a learned filter.

Static rules are patterns over (program so far, candidate) that can never
help: repeating a step, undoing one, or overwriting the same cells with the
same predicate. The learned filter is a logistic regression over cheap
features of (block, candidate), trained on whether evaluated candidates
raised quality in the blocks of the same kind already searched (`Pruners`). It
spends a little time on features to skip the expensive part, applying the
candidate and re-scoring the block. A small, seeded share of the candidates it
would reject is still evaluated so that it keeps seeing fresh labels.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
import pandas as pd

from rlqopt.cleaning.expr import Lit, plain
from rlqopt.cleaning.quality.base import CellMask
from rlqopt.cleaning.textdist import edit_cost
from rlqopt.cleaning.transformations import Clip, ConditionalAssign, FindReplace, Transformation

StaticRule = Callable[[Sequence[Transformation], Transformation], bool]


def _repeat(program: Sequence[Transformation], t: Transformation) -> bool:
    return t in program


def _undo(program: Sequence[Transformation], t: Transformation) -> bool:
    return isinstance(t, FindReplace) and any(
        isinstance(p, FindReplace) and p.attr == t.attr and p.old == t.new and p.new == t.old for p in program
    )


def _overwrite(program: Sequence[Transformation], t: Transformation) -> bool:
    return isinstance(t, ConditionalAssign) and any(
        isinstance(p, ConditionalAssign) and p.when == t.when and p.target == t.target for p in program
    )


def _reclip(program: Sequence[Transformation], t: Transformation) -> bool:
    return isinstance(t, Clip) and any(isinstance(p, Clip) and (p.attr, p.side) == (t.attr, t.side) for p in program)


def _noop(program: Sequence[Transformation], t: Transformation) -> bool:
    return isinstance(t, FindReplace) and t.old == t.new


STATIC_RULES: dict[str, StaticRule] = {
    "no_repeat": _repeat,
    "no_undo": _undo,
    "no_overwrite": _overwrite,
    "no_reclip": _reclip,
    "no_noop": _noop,
}


def statically_pruned(program: Sequence[Transformation], t: Transformation) -> str | None:
    """The name of the first static rule that rejects `t` after `program`, or None."""
    for name, rule in STATIC_RULES.items():
        if rule(program, t):
            return name
    return None


_OPS = ("find_replace", "conditional_assign", "clip", "default", "regex_normalise", "delete_rows", "merge_duplicates")


def featurise(df: pd.DataFrame, candidates: Sequence[Transformation], focus: CellMask, depth: int) -> np.ndarray:
    """Cheap features of each candidate on a block (one row each): what kind of edit, how much it touches,
    how common the value it writes and the values it overwrites are, and how far it moves them."""
    n = max(len(df), 1)
    counts: dict[str, dict[object, int]] = {}
    rows_out = []
    for t in candidates:
        onehot = [float(t.op == op) for op in _OPS]
        rows = t.touched_rows(df)
        touched = float(rows.sum())
        rule = t.rule()
        target = rule.target if rule is not None else None
        focus_share = float((rows & focus[target]).sum() / touched) if target in focus and touched else 0.0
        new_freq = old_freq = cost = 0.0
        if rule is not None and isinstance(rule.value, Lit) and touched:
            if rule.target not in counts:
                counts[rule.target] = {plain(k): int(v) for k, v in df[rule.target].value_counts().items()}
            freq = counts[rule.target]
            new_value = rule.value.value
            new_freq = freq.get(new_value, 0) / n
            olds = [plain(v) for v in df[rule.target].to_numpy()[rows]]
            distinct = list(dict.fromkeys(olds))
            old_freq = float(np.mean([freq.get(v, 0) for v in olds])) / n
            cost = float(np.mean([edit_cost(v, new_value) for v in distinct[:4]]))
        rows_out.append([*onehot, touched / n, focus_share, new_freq, old_freq, cost, float(depth), np.log1p(n)])
    return np.asarray(rows_out, dtype=float).reshape(len(rows_out), len(_OPS) + 7)


@dataclass
class LearnedPruner:
    """Logistic-regression filter over candidate features, refitted after every block.

    Prediction is a dot product over the standardised features (the fitted
    scaler and coefficients are copied out of scikit-learn), because one
    sklearn call per candidate would cost more than the evaluation it saves.
    """

    threshold: float = 0.1
    explore: float = 0.05
    min_samples: int = 40
    seed: int = 0
    features: list[np.ndarray] = field(default_factory=list)
    labels: list[bool] = field(default_factory=list)
    refit_growth: float = 1.5
    window: int = 4000
    _weights: tuple[np.ndarray, np.ndarray, np.ndarray, float] | None = None
    _fitted_on: int = 0
    _rng: np.random.Generator = field(init=False)

    def __post_init__(self) -> None:
        self._rng = np.random.default_rng(self.seed)

    @property
    def trained(self) -> bool:
        return self._weights is not None

    @property
    def fitted_on(self) -> int:
        """How many outcomes the current weights were fitted on: changes exactly when the weights do."""
        return self._fitted_on

    def reseed(self, key: str) -> None:
        """Draw this block's exploration from (seed, block content) rather than from one stream across blocks,
        so a block's search depends on the block and the weights alone, not on how many draws earlier blocks
        took: what lets blocks be searched on other workers and still give the serial program."""
        self._rng = np.random.default_rng([self.seed, int(key[:15], 16)])

    def fresh(self) -> LearnedPruner:
        """A copy with these weights and no recorded outcomes: what a block searched elsewhere starts from."""
        return replace(self, features=[], labels=[])

    def probability(self, x: np.ndarray) -> np.ndarray:
        if self._weights is None:
            return np.ones(len(x))
        mean, scale, coef, intercept = self._weights
        z = ((x - mean) / scale) @ coef + intercept
        return 1.0 / (1.0 + np.exp(-np.clip(z, -50, 50)))

    def keep(self, x: np.ndarray) -> np.ndarray:
        """Which candidates (rows of `x`) to evaluate."""
        if self._weights is None:
            return np.ones(len(x), dtype=bool)
        return (self.probability(x) >= self.threshold) | (self._rng.random(len(x)) < self.explore)

    def record(self, x: np.ndarray, useful: bool) -> None:
        self.features.append(x)
        self.labels.append(useful)

    def fit(self) -> None:
        """Refit on the latest `window` outcomes once the data has grown by `refit_growth` since the last fit."""
        if len(self.labels) < max(self.min_samples, self.refit_growth * self._fitted_on):
            return
        y = np.asarray(self.labels[-self.window :], dtype=bool)
        if y.all() or not y.any():
            return
        self._fitted_on = len(self.labels)
        from sklearn.linear_model import LogisticRegression

        x = np.vstack(self.features[-self.window :])
        mean = x.mean(axis=0)
        scale = x.std(axis=0)
        scale[scale == 0] = 1.0
        model = LogisticRegression(class_weight="balanced", max_iter=200)
        model.fit((x - mean) / scale, y)
        self._weights = (mean, scale, model.coef_[0], float(model.intercept_[0]))


@dataclass
class Pruners:
    """One learned pruner per kind of block: the class of the term whose violations made it. Candidates differ
    by kind (an FD block's repairs write a value its group holds; a rare value's block is one row, where the
    repair's value is one the block lacks), and one model fitted on the first kind pruned most of the next
    kind's repairs before it had seen one of them (adult, 2,000 rows: 281 of 339). A kind's pruner starts
    untrained, so it prunes nothing until its own blocks have taught it."""

    start: LearnedPruner
    by_kind: dict[str, LearnedPruner] = field(default_factory=dict)

    def of(self, kind: str) -> LearnedPruner:
        if kind not in self.by_kind:
            self.by_kind[kind] = self.start.fresh()
        return self.by_kind[kind]

    def snapshot(self) -> Pruners:
        """Every kind's weights without its outcomes: what blocks searched elsewhere start from."""
        return Pruners(self.start, {kind: p.fresh() for kind, p in self.by_kind.items()})
