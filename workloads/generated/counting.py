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

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Reference:
    """A join of `child`'s foreign key to `parent`'s primary key, as row indices."""

    child: str
    parent: str
    parent_rows: np.ndarray  # for each child row, the 0-based row of the parent it references (-1: NULL)
    parent_count: int  # rows of the parent
    # The child rows that reference a parent, and the parent row of each (derived once, used on every count).
    referencing: np.ndarray = field(init=False, repr=False, compare=False)
    referenced: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        referencing = np.flatnonzero(self.parent_rows >= 0)
        object.__setattr__(self, "referencing", referencing)
        object.__setattr__(self, "referenced", self.parent_rows[referencing])

    def to_child(self, parent_values: np.ndarray) -> np.ndarray:
        """Per child row, the value of the parent row it references (0 for a NULL reference)."""
        out = np.zeros(len(self.parent_rows), dtype=parent_values.dtype)
        out[self.referencing] = parent_values[self.referenced]
        return out

    def to_parent(self, child_values: np.ndarray) -> np.ndarray:
        """Per parent row, the sum of the values of the child rows referencing it."""
        return np.bincount(self.referenced, weights=child_values[self.referencing], minlength=self.parent_count)


def _rooted(relations: list[str], tree: list[Reference]) -> list[tuple[str, Reference | None]]:
    """The relations from the first one outwards, each with the edge to the one it hangs from."""
    if len(tree) != len(relations) - 1:
        raise ValueError(f"{len(tree)} edges cannot span {len(relations)} relations as a tree")
    order: list[tuple[str, Reference | None]] = [(relations[0], None)]
    placed = {relations[0]}
    while len(order) < len(relations):
        edge = next(e for e in tree if (e.child in placed) != (e.parent in placed))
        alias = edge.parent if edge.child in placed else edge.child
        order.append((alias, edge))
        placed.add(alias)
    return order


def tree_rows(weights: dict[str, np.ndarray], tree: list[Reference]) -> float:
    """Rows of the join of the relations in `weights` (1.0 for a row the filters keep, 0.0 for one they drop)
    along `tree`, a spanning tree of them."""
    order = _rooted(list(weights), tree)
    inner = {alias: weights[alias].astype(float) for alias in weights}
    for alias, edge in reversed(order[1:]):  # leaves first: fold each relation into the one it hangs from
        assert edge is not None
        if edge.child == alias:
            inner[edge.parent] *= edge.to_parent(inner[alias])
        else:
            inner[edge.child] *= edge.to_child(inner[alias])
    return float(inner[order[0][0]].sum())


def cycle_rows(weights: dict[str, np.ndarray], tree: list[Reference], closing: list[Reference]) -> int:
    """Rows of the same join with the `closing` edges too. Materialises the tree's result: bound it first."""
    order = _rooted(list(weights), tree)
    alive = {alias: weights[alias] > 0 for alias in weights}

    def reduce(target: str, source: str, edge: Reference) -> None:
        """Keep the rows of `target` that join a live row of `source`."""
        if edge.child == target:
            alive[target] &= edge.to_child(alive[source])
        else:
            alive[target] &= edge.to_parent(alive[source].astype(float)) > 0

    for alias, edge in reversed(order[1:]):
        assert edge is not None
        reduce(edge.parent if edge.child == alias else edge.child, alias, edge)
    for alias, edge in order[1:]:
        assert edge is not None
        reduce(alias, edge.parent if edge.child == alias else edge.child, edge)
    root = order[0][0]
    rows = {root: np.flatnonzero(alive[root])}  # one entry per result row so far: each relation's row index
    for alias, edge in order[1:]:
        assert edge is not None
        if edge.parent == alias:  # each row references exactly one (live) parent row
            rows[alias] = edge.parent_rows[rows[edge.child]]
            continue
        children = np.flatnonzero(alive[alias])
        children = children[np.argsort(edge.parent_rows[children], kind="stable")]
        keys = edge.parent_rows[children]
        starts = np.searchsorted(keys, rows[edge.parent], "left")
        counts = np.searchsorted(keys, rows[edge.parent], "right") - starts
        extended = np.repeat(np.arange(len(counts)), counts)
        offsets = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
        rows = {a: r[extended] for a, r in rows.items()}
        rows[alias] = children[np.repeat(starts, counts) + offsets]
    kept = np.ones(len(rows[root]), dtype=bool)
    for edge in closing:
        kept &= edge.parent_rows[rows[edge.child]] == rows[edge.parent]
    return int(kept.sum())
