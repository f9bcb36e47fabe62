"""Cell-level repair accuracy against a ground truth, the measure the data-repair literature reports.

Precision is the share of changed cells that now equal the truth; recall is
the share of wrong cells that now equal the truth. Frames must be row-aligned
(same index and columns); values compare as text so that "10018" and 10018
count as the same cell.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd


@dataclass(frozen=True)
class RepairScores:
    errors: int
    changed: int
    correct: int
    precision: float
    recall: float
    f1: float


def _text(df: pd.DataFrame) -> np.ndarray:
    return df.astype(object).where(df.notna(), None).astype(str).to_numpy()


def repair_scores(dirty: pd.DataFrame, repaired: pd.DataFrame, clean: pd.DataFrame) -> dict[str, RepairScores]:
    """Scores for every column and for the whole table (key ``"all"``)."""
    if not (dirty.index.equals(repaired.index) and dirty.index.equals(clean.index)):
        raise ValueError("dirty, repaired and clean frames must have the same rows (row deletions cannot be scored)")
    columns = list(clean.columns)
    d, r, c = _text(dirty[columns]), _text(repaired[columns]), _text(clean[columns])
    wrong, changed, right = d != c, r != d, r == c
    out: dict[str, RepairScores] = {}
    for name, sel in [("all", slice(None)), *((col, i) for i, col in enumerate(columns))]:
        errors, n_changed = int(wrong[:, sel].sum()), int(changed[:, sel].sum())
        fixed = int((changed & right)[:, sel].sum())
        precision = fixed / n_changed if n_changed else 1.0
        recall = fixed / errors if errors else 1.0
        f1 = 2 * precision * recall / (precision + recall) if precision + recall else 0.0
        out[name] = RepairScores(errors, n_changed, fixed, precision, recall, f1)
    return out
