"""The query graph of one SELECT block: relations are vertices, join predicates are edges.

Relations are numbered 0..n-1 and every set of relations is an int bitmask, so
enumerators can test connectivity and neighbourhoods with a few integer
operations instead of building Python sets (DPccp touches millions of sets on
the 17-relation JOB queries).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field

from sqlglot import exp

# The comparison operators a join edge can carry; anything else (OR, LIKE,
# functions of both sides) is "other". The featuriser one-hots this field.
EDGE_OPS = ("=", "!=", "<", ">", "<=", ">=", "other")


@dataclass(frozen=True)
class ColumnRef:
    """A column of one relation of the block, by the relation's alias."""

    alias: str
    column: str


@dataclass(frozen=True)
class Relation:
    """A vertex: a base table, a derived table, or a fixed unit (an outer join kept verbatim).

    `tables` maps each alias inside the vertex to its base table (or None for a
    derived table), which is what the catalog needs for row counts, NDVs and
    indexes. `source` is the FROM item exactly as written.
    """

    alias: str
    source: exp.Expr = field(compare=False, repr=False)
    tables: tuple[tuple[str, str | None], ...]
    predicates: tuple[exp.Expr, ...] = field(compare=False, repr=False)
    kind: str = "table"  # "table" | "derived" | "unit"

    @property
    def table(self) -> str | None:
        """The base table of a plain table vertex (None for derived tables and units)."""
        return self.tables[0][1] if self.kind == "table" else None

    @property
    def aliases(self) -> frozenset[str]:
        return frozenset(a for a, _ in self.tables)


@dataclass(frozen=True)
class Edge:
    """A join predicate between exactly two relations (by index, left < right)."""

    left: int
    right: int
    predicate: exp.Expr = field(compare=False, repr=False)
    op: str
    # For a plain `col op col` comparison, the two columns in (left, right) order.
    columns: tuple[ColumnRef, ColumnRef] | None

    def __post_init__(self) -> None:
        if self.op not in EDGE_OPS:
            raise ValueError(f"edge operator {self.op!r} is not one of {EDGE_OPS}")
        if not 0 <= self.left < self.right:
            raise ValueError(f"edge endpoints must satisfy 0 <= left < right, got {self.left}, {self.right}")

    @property
    def mask(self) -> int:
        return (1 << self.left) | (1 << self.right)


@dataclass(frozen=True, eq=False)
class QueryGraph:
    """Compared and hashed by identity: estimators cache per-graph facts in weak dictionaries."""

    relations: tuple[Relation, ...]
    edges: tuple[Edge, ...]
    # Conjuncts that are neither local nor binary (subqueries, outer references,
    # three or more relations, constants): kept in WHERE, ignored by estimators.
    residual: tuple[exp.Expr, ...] = field(compare=False, repr=False, default=())
    adjacency: tuple[int, ...] = field(init=False, compare=False, repr=False)

    def __post_init__(self) -> None:
        adj = [0] * len(self.relations)
        for e in self.edges:
            adj[e.left] |= 1 << e.right
            adj[e.right] |= 1 << e.left
        object.__setattr__(self, "adjacency", tuple(adj))

    @property
    def n(self) -> int:
        return len(self.relations)

    @property
    def full_mask(self) -> int:
        return (1 << self.n) - 1

    def index(self, alias: str) -> int:
        for i, rel in enumerate(self.relations):
            if alias in rel.aliases:
                return i
        raise KeyError(f"no relation with alias {alias!r}")

    def neighbours(self, mask: int) -> int:
        """Relations adjacent to `mask` and not in it."""
        out = 0
        for i in bits(mask):
            out |= self.adjacency[i]
        return out & ~mask

    def connected(self, mask: int) -> bool:
        if mask == 0:
            return False
        reached = mask & -mask
        frontier = reached
        while frontier:
            frontier = self.neighbours(reached) & mask
            reached |= frontier
        return reached == mask

    def components(self) -> list[int]:
        left, out = self.full_mask, []
        while left:
            comp = frontier = left & -left
            while frontier:
                frontier = self.neighbours(comp) & left
                comp |= frontier
            out.append(comp)
            left &= ~comp
        return out

    def edges_between(self, a: int, b: int) -> list[Edge]:
        return [e for e in self.edges if (e.mask & a) and (e.mask & b)]

    def edges_within(self, mask: int) -> list[Edge]:
        return [e for e in self.edges if e.mask & mask == e.mask]


def bits(mask: int) -> Iterator[int]:
    """Indices of the set bits of `mask`, lowest first."""
    while mask:
        low = mask & -mask
        yield low.bit_length() - 1
        mask ^= low
