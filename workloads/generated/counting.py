"""Exact join sizes of foreign-key joins, counted from the data with numpy.

The query generator keeps only instances whose joins yield at least one row and not too many, so
that a workload is non-empty and a good plan stays cheap. Over a spanning tree of the query's
joins, `tree_rows` counts by messages (each child row sends its weight to its parent row, each
parent row hands its weight to its children): one pass per edge, however large the result. The
edges that close a cycle can only remove rows; `cycle_rows` applies them to the tree's result,
materialised as row indices after a full semi-join reduction (Yannakakis), so that no intermediate
is larger than the tree's result, which the caller has already bounded.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Reference:
    """A join of `child`'s foreign key to `parent`'s primary key, as row indices."""

    child: str
    parent: str
    parent_rows: np.ndarray  # for each child row, the 0-based row of the parent it references (-1: NULL)


def _participation(weights: dict[str, np.ndarray], tree: list[Reference], alias: str) -> np.ndarray:
    """Per row of `alias`: how many rows of the tree's join it is part of."""

    def subtree(alias: str, via: Reference | None) -> np.ndarray:
        out = weights[alias].astype(float)
        for edge in tree:
            if edge is via:
                continue
            if edge.child == alias:
                parent = subtree(edge.parent, edge)
                out *= np.where(edge.parent_rows >= 0, parent[np.maximum(edge.parent_rows, 0)], 0.0)
            elif edge.parent == alias:
                child = subtree(edge.child, edge)
                keep = edge.parent_rows >= 0
                out *= np.bincount(edge.parent_rows[keep], weights=child[keep], minlength=len(out))
        return out

    return subtree(alias, None)


def _check_tree(weights: dict[str, np.ndarray], tree: list[Reference]) -> None:
    if len(tree) != len(weights) - 1:
        raise ValueError(f"{len(tree)} edges cannot span {len(weights)} relations as a tree")


def tree_rows(weights: dict[str, np.ndarray], tree: list[Reference]) -> float:
    """Rows of the join of the relations in `weights` (1.0 for a row the filters keep, 0.0 for one they drop)
    along `tree`, a spanning tree of them."""
    _check_tree(weights, tree)
    return float(_participation(weights, tree, next(iter(weights))).sum())


def cycle_rows(weights: dict[str, np.ndarray], tree: list[Reference], closing: list[Reference]) -> int:
    """Rows of the same join with the `closing` edges too. Materialises the tree's result: bound it first."""
    _check_tree(weights, tree)
    alive = {a: np.flatnonzero(_participation(weights, tree, a) > 0) for a in weights}
    root = next(iter(weights))
    rows = {root: alive[root]}  # one entry per result row so far: each relation's row index
    pending = list(tree)
    while pending:
        edge = next(e for e in pending if (e.child in rows) != (e.parent in rows))
        pending.remove(edge)
        if edge.child in rows:  # each row references exactly one (surviving) parent row
            rows[edge.parent] = edge.parent_rows[rows[edge.child]]
            continue
        children = alive[edge.child][np.argsort(edge.parent_rows[alive[edge.child]], kind="stable")]
        keys = edge.parent_rows[children]
        starts = np.searchsorted(keys, rows[edge.parent], "left")
        counts = np.searchsorted(keys, rows[edge.parent], "right") - starts
        extended = np.repeat(np.arange(len(counts)), counts)
        offsets = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
        rows = {a: r[extended] for a, r in rows.items()}
        rows[edge.child] = children[np.repeat(starts, counts) + offsets]
    kept = np.ones(len(rows[root]), dtype=bool)
    for edge in closing:
        kept &= edge.parent_rows[rows[edge.child]] == rows[edge.parent]
    return int(kept.sum())
