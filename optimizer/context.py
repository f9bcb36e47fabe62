"""What a cost model sees while costing plans of one query graph: memoised cardinalities and index facts."""

from __future__ import annotations

from collections.abc import Callable

from rlqopt.optimizer.cardinality import Estimator
from rlqopt.optimizer.graph import QueryGraph


class PlanningContext:
    """One graph plus one estimator, with every sub-join cardinality memoised by bitmask.

    `probe_index[i]` is the set (bitmask) of relations from which relation i
    can be reached through an index: an equality edge whose column on i's
    side is indexed. CM1 uses it to decide on index nested-loop joins.
    """

    def __init__(self, graph: QueryGraph, estimator: Estimator) -> None:
        self.graph = graph
        self.estimator = estimator
        estimator.prepare(graph)
        # rows(mask): estimated rows of the sub-join over mask. The memo's own __getitem__, because cost
        # models call it millions of times in a 17-relation DP and a hit is then one C-level dict lookup.
        fast = getattr(estimator, "rows_function", None)  # an estimator's own mask -> rows function, if it has one
        estimate: Callable[[int], float] = (
            fast(graph) if fast is not None else lambda mask: estimator.estimate(graph, mask).rows
        )
        self.rows: Callable[[int], float] = _RowsMemo(estimate).__getitem__
        self.probe_index = tuple(self._probe_index(i) for i in range(graph.n))
        self.base_rows = tuple(self._base_rows(i) for i in range(graph.n))

    def _base_rows(self, i: int) -> float:
        """Unfiltered rows of a base table; a derived table or fixed unit counts its own rows."""
        table = self.graph.relations[i].table
        return float(self.estimator.catalog.rows(table)) if table else self.rows(1 << i)

    def _probe_index(self, i: int) -> int:
        rel = self.graph.relations[i]
        if rel.table is None:
            return 0
        indexed = self.estimator.catalog.indexed(rel.table)
        out = 0
        for e in self.graph.edges:
            if e.op != "=" or e.columns is None or not (e.mask >> i) & 1:
                continue
            own, other = (e.columns[0], e.right) if e.left == i else (e.columns[1], e.left)
            if own.column in indexed:  # both stored names
                out |= 1 << other
        return out

    def selection_factor(self, i: int) -> float:
        """δ_r: the fraction of relation i's rows its local predicates keep (the featuriser's scaling)."""
        return min(1.0, self.rows(1 << i) / max(1.0, self.base_rows[i]))


class _RowsMemo(dict[int, float]):
    """Sub-join rows by bitmask, asking the estimator only on a miss."""

    def __init__(self, estimate: Callable[[int], float]) -> None:
        super().__init__()
        self.estimate = estimate

    def __missing__(self, mask: int) -> float:
        rows = self[mask] = self.estimate(mask)
        return rows
