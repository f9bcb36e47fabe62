"""ML-oriented quality: how well a classifier predicts one column from others (the thesis' model accuracy)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import pandas as pd

from rlqopt.cleaning.expr import missing
from rlqopt.cleaning.quality.base import CellMask, QualityFunction, Separability


@dataclass(frozen=True, eq=False)
class ModelAccuracy(QualityFunction):
    """ML-oriented quality: the cross-validated accuracy of a classifier predicting `label` from `features`.

    Cross-validated predictions give every row a held-out prediction, so the
    violating cells are the labels the model gets wrong.
    """

    label: str
    features: tuple[str, ...]
    model: Literal["tree", "logistic"] = "tree"
    folds: int = 3
    seed: int = 0
    name: str = "model_accuracy"
    separability: Separability = "table"

    def attributes(self) -> tuple[str, ...]:
        return (*self.features, self.label)

    def _predictions(self, df: pd.DataFrame) -> tuple[np.ndarray, np.ndarray] | None:
        from sklearn.linear_model import LogisticRegression
        from sklearn.model_selection import KFold, cross_val_predict
        from sklearn.tree import DecisionTreeClassifier

        known = ~missing(df[self.label])
        data = df[known]
        if len(data) < 2 * self.folds or data[self.label].nunique() < 2:
            return None
        x = np.column_stack(
            [
                data[f].astype(float).fillna(0).to_numpy()
                if pd.api.types.is_numeric_dtype(data[f])
                else pd.factorize(data[f])[0]
                for f in self.features
            ]
        )
        y = pd.factorize(data[self.label])[0]
        clf = (
            DecisionTreeClassifier(max_depth=6, random_state=self.seed)
            if self.model == "tree"
            else LogisticRegression(max_iter=500)
        )
        pred = cross_val_predict(clf, x, y, cv=KFold(self.folds, shuffle=True, random_state=self.seed))
        return np.asarray(known, dtype=bool), pred != y

    def score(self, df: pd.DataFrame) -> float:
        out = self._predictions(df)
        return 1.0 if out is None else float(1.0 - out[1].mean())

    def violations(self, df: pd.DataFrame) -> CellMask:
        out = self._predictions(df)
        if out is None:
            return {}
        known, wrong = out
        rows = np.zeros(len(df), dtype=bool)
        rows[np.flatnonzero(known)[wrong]] = True
        return {self.label: rows}
