"""Block-wise decomposition: split the table into independent pieces that can be searched one at a time.

With a partition attribute, each of its groups that holds a violating cell is
a block. Otherwise blocks come from how violations link records, one
constraint at a time: each violating left-hand-side group of an FD (or an
FD-shaped denial constraint), each connected component of a general denial
constraint's violating pairs, each row whose FD key is wrong with both its
groups (`Misplaced`), and the violating rows of a per-cell check.
Functions scored on the whole table (correlation, model accuracy) cannot be
decomposed and contribute one block of all their violating rows. Linking
records across all constraints at once tends to give one component holding
the whole table (it does on hospital), which would defeat the point.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from rlqopt.cleaning.quality.base import QualityFunction
from rlqopt.cleaning.quality.denial import DenialConstraint, fd_of
from rlqopt.cleaning.quality.misplaced import Misplaced


@dataclass(frozen=True)
class Block:
    rows: np.ndarray
    source: str
    terms: tuple[int, ...] = ()  # the indices in `quality.terms()` of the terms that made it (none: a partition group)


def _components(n: int, left: np.ndarray, right: np.ndarray) -> list[np.ndarray]:
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    graph = coo_matrix((np.ones(len(left)), (left, right)), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    touched = np.zeros(n, dtype=bool)
    touched[left] = True
    touched[right] = True
    return [np.flatnonzero((labels == lab) & touched) for lab in np.unique(labels[touched])]


def _term_blocks(df: pd.DataFrame, term: QualityFunction) -> list[np.ndarray]:
    fd = fd_of(term)
    if fd is not None:
        return fd.violating_groups(df)
    if isinstance(term, Misplaced):
        return term.blocks(df)
    if isinstance(term, DenialConstraint):
        pairs = term.violating_pairs(df)
        if pairs.empty:
            return []
        return _components(len(df), pairs["l__pos"].to_numpy(), pairs["r__pos"].to_numpy())
    mask = term.violations(df)
    rows = np.zeros(len(df), dtype=bool)
    for cells in mask.values():
        rows |= cells
    return [np.flatnonzero(rows)] if rows.any() else []


def partition(df: pd.DataFrame, quality: QualityFunction, by: str | None = None) -> list[Block]:
    """Blocks of row positions in `df`, deduplicated, in a deterministic order."""
    made: dict[bytes, tuple[np.ndarray, str, list[int]]] = {}
    candidates: list[tuple[np.ndarray, str, int | None]]
    if by is not None:
        violating = np.zeros(len(df), dtype=bool)
        for cells in quality.violations(df).values():
            violating |= cells
        codes, _ = pd.factorize(df[by], use_na_sentinel=False)
        candidates = [(np.flatnonzero(codes == c), f"{by} group", None) for c in np.unique(codes[violating])]
    else:
        candidates = [(rows, t.name, i) for i, t in enumerate(quality.terms()) for rows in _term_blocks(df, t)]
    for rows, source, term in candidates:
        if not len(rows):
            continue
        sig = np.sort(rows).tobytes()
        if sig not in made:
            made[sig] = (np.sort(rows), source, [])
        if term is not None and term not in made[sig][2]:  # the same rows from another term (FDs sharing a
            made[sig][2].append(term)  # left-hand side): one block for both
    return [Block(rows, source, tuple(terms)) for rows, source, terms in made.values()]
