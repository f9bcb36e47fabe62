"""DQ's featurisation of a join decision (thesis §1.1): a vector for (query graph, contraction).

Layout, with A the attribute universe of the schema (every ``table.column``, sorted):

* state block ``A_G`` (|A|): the attributes the query references, each set to
  the selection reduction factor delta_r of its relation (filtered rows / table rows);
* candidate blocks, for a contraction of the left input L with the right input R:
  ``A_L`` (|A|) and ``A_R`` (|A|), the same delta-scaled one-hots restricted to L and R
  (together with A_G: V_rel, 3·|A|);
  ``V_cond`` (N·(|A|+4)): one slot per join predicate between L and R, each a
  two-hot of its attributes plus a one-hot of its operator in (=, !=, <, >);
  optional ``physical`` (3): the operator the cost model picks (hash / index-NL / sort-merge);
  optional ``indexed`` (|A|): the indexed attributes of R when R is a base relation;
  optional ``cardinality`` (3), an addition of ours, not the thesis's: log10 of the
  estimated rows of L, R and their join, so the network need not infer sizes from delta alone.

A relation's attributes are the columns the query mentions for it (in join or
local predicates): the thesis's "attributes visible in G". The same table under
two aliases maps onto the same attributes; the larger delta wins. Predicate
slots are sorted by attribute index so a predicate set always lands the same way;
a contraction with more than N predicates keeps the first N.

Everything that fixes the layout goes into ``describe()``, which the model
manifest stores, so a model refuses to load against a different schema.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import sqlglot
from sqlglot import exp

from rlqopt.optimizer.catalog import Catalog
from rlqopt.optimizer.enumerators.dpccp import csg_cmp_pairs
from rlqopt.optimizer.graph import Edge, QueryGraph

FEATURIZER_VERSION = 1
COND_OPS = ("=", "!=", "<", ">")
# The graph's operators folded onto the thesis's four; "other" (non-comparison) predicates get no operator bit.
OP_INDEX: dict[str, int | None] = {"=": 0, "!=": 1, "<": 2, "<=": 2, ">": 3, ">=": 3, "other": None}
PHYSICAL_OPS = ("hash", "index_nl", "sort_merge")
# Not in the thesis: log10 of the estimated rows of L, R and L join R, divided by CARDINALITY_SCALE.
CARDINALITY_FEATURES = ("log_rows_left", "log_rows_right", "log_rows_out")
CARDINALITY_SCALE = 10.0


@dataclass(frozen=True)
class Schema:
    """Column names per table and the (table, column) pairs that carry an index."""

    columns: Mapping[str, tuple[str, ...]]
    indexed: frozenset[tuple[str, str]] = frozenset()

    @classmethod
    def from_ddl(cls, *ddl: str, dialect: str = "postgres") -> Schema:
        """Read CREATE TABLE and CREATE INDEX statements; PRIMARY KEY columns count as indexed."""
        columns: dict[str, tuple[str, ...]] = {}
        indexed: set[tuple[str, str]] = set()
        for stmt in sqlglot.parse("\n".join(ddl), read=dialect):
            if not isinstance(stmt, exp.Create):
                continue
            target = stmt.this
            if isinstance(target, exp.Schema) and isinstance(target.this, exp.Table):
                table = target.this.name.lower()
                defs = [d for d in target.expressions if isinstance(d, exp.ColumnDef)]
                columns[table] = tuple(d.name.lower() for d in defs)
                for d in defs:
                    if any(isinstance(c.kind, exp.PrimaryKeyColumnConstraint) for c in d.constraints):
                        indexed.add((table, d.name.lower()))
                for pk in target.find_all(exp.PrimaryKey):
                    indexed.update((table, c.name.lower()) for c in pk.find_all(exp.Identifier))
            elif isinstance(target, exp.Index) and isinstance(target.args.get("table"), exp.Table):
                table = target.args["table"].name.lower()
                params = target.args.get("params")
                for col in params.find_all(exp.Column) if params is not None else ():
                    indexed.add((table, col.name.lower()))
        if not columns:
            raise ValueError("schema DDL defines no tables (expected CREATE TABLE statements)")
        unknown = sorted(f"{t}.{c}" for t, c in indexed if c not in columns.get(t, ()))
        if unknown:
            raise ValueError(f"indexes name columns the schema does not define: {', '.join(unknown)}")
        return cls(columns, frozenset(indexed))

    @classmethod
    def from_catalog(cls, tables: Iterable[str], catalog: Catalog) -> Schema:
        """The schema of a live database: every column of ``tables``, indexed ones per the engine's stats.

        Each table is read under its stored name (``tables`` as `Connector.tables` lists them) and
        entered in the featurizer's attribute space, which ignores case (``_attribute``) like `from_ddl`;
        two tables, or two columns of a table, whose names differ only in case are refused, not merged.
        """
        columns: dict[str, tuple[str, ...]] = {}
        indexed: set[tuple[str, str]] = set()
        for table in sorted(tables):
            cols = catalog.columns(table)
            if cols is None:
                raise ValueError(f"table {table!r} does not exist in the database")
            key, attrs = table.lower(), tuple(c.lower() for c in cols)
            if key in columns or len(set(attrs)) < len(attrs):
                raise ValueError(f"table {table!r}: names that differ only in case share one featurizer attribute")
            columns[key] = attrs
            indexed.update((key, c.lower()) for c in catalog.indexed(table))
        if not columns:
            raise ValueError("the database has no tables to build a featurizer schema from")
        return cls(columns, frozenset(indexed))


@dataclass(frozen=True)
class CandidateLayout:
    """Where each block of a candidate vector starts (offsets into the action vector; None when the block is off).

    One definition for `Featurizer.candidates` and the planner's fast scorer, which splits the network's
    first layer along these blocks instead of materialising the vectors.
    """

    n_attributes: int
    left: int
    right: int
    cond: int
    n_slots: int
    slot_width: int
    physical: int | None
    indexed: int | None
    cardinality: int | None
    width: int


@dataclass(frozen=True)
class QueryEncoding:
    """Per-query arrays the featuriser reuses for every contraction of that query."""

    rel_attrs: np.ndarray  # [n, |A|] delta-scaled one-hots of each relation's attributes
    rel_indexed: np.ndarray  # [n, |A|] 1 where the relation (a base table) has an index on the attribute
    base: np.ndarray  # [n] bool: the vertex is a plain base table
    # Edges in V_cond slot order (by their lowest, then highest attribute), sorted once per query
    # rather than once per contraction step.
    edge_masks: np.ndarray  # [E] int64 bitmask of the two relations of each edge
    edge_slots: np.ndarray  # [E, |A| + 4] V_cond slot of each edge
    state: np.ndarray  # [|A|] A_G


class Featurizer:
    def __init__(
        self,
        schema: Schema,
        max_predicates: int,
        physical_block: bool = False,
        index_block: bool = False,
        cardinality_block: bool = False,
    ) -> None:
        if max_predicates < 1:
            raise ValueError(f"max_predicates (N) must be >= 1, got {max_predicates}")
        self.schema = schema
        self.attributes = tuple(sorted(f"{t}.{c}" for t, cols in schema.columns.items() for c in cols))
        self.attr_index = {a: i for i, a in enumerate(self.attributes)}
        self.max_predicates = max_predicates
        self.physical_block = physical_block
        self.index_block = index_block
        self.cardinality_block = cardinality_block

    @property
    def n_attributes(self) -> int:
        return len(self.attributes)

    @property
    def state_dim(self) -> int:
        return self.n_attributes

    @property
    def action_dim(self) -> int:
        return self.layout.width

    @property
    def layout(self) -> CandidateLayout:
        a = self.n_attributes
        offset = 2 * a + self.max_predicates * (a + len(COND_OPS))
        blocks: list[int | None] = []
        for on, size in (
            (self.physical_block, len(PHYSICAL_OPS)),
            (self.index_block, a),
            (self.cardinality_block, len(CARDINALITY_FEATURES)),
        ):
            blocks.append(offset if on else None)
            offset += size if on else 0
        physical, indexed, cardinality = blocks
        return CandidateLayout(
            n_attributes=a, left=0, right=a, cond=2 * a, n_slots=self.max_predicates, slot_width=a + len(COND_OPS),
            physical=physical, indexed=indexed, cardinality=cardinality, width=offset,
        )  # fmt: skip

    def describe(self) -> dict[str, Any]:
        """The layout, for the model manifest: any change here makes saved weights meaningless."""
        digest = hashlib.sha256("\n".join(self.attributes).encode()).hexdigest()[:16]
        indexed = sorted(f"{t}.{c}" for t, c in self.schema.indexed)
        return {
            "featurizer": "dq-join",
            "version": FEATURIZER_VERSION,
            "n_attributes": self.n_attributes,
            "attributes_sha256": digest,
            "tables": sorted(self.schema.columns),
            "max_predicates": self.max_predicates,
            "cond_ops": list(COND_OPS),
            "physical_block": self.physical_block,
            "physical_ops": list(PHYSICAL_OPS) if self.physical_block else [],
            "index_block": self.index_block,
            "cardinality_block": self.cardinality_block,
            "cardinality_scale": CARDINALITY_SCALE if self.cardinality_block else None,
            "indexed_sha256": hashlib.sha256("\n".join(indexed).encode()).hexdigest()[:16] if self.index_block else "",
        }

    def _attribute(self, table: str | None, column: str, where: str) -> int:
        key = f"{(table or '').lower()}.{column.lower()}"
        if key not in self.attr_index:
            raise ValueError(f"{where}: attribute {key!r} is not in the featurizer's schema")
        return self.attr_index[key]

    def encode(self, graph: QueryGraph, selectivity: Sequence[float]) -> QueryEncoding:
        """Per-relation and per-edge vectors for one query; ``selectivity[r]`` is delta_r in (0, 1]."""
        if len(selectivity) != graph.n:
            raise ValueError(f"need one selectivity per relation ({graph.n}), got {len(selectivity)}")
        a = self.n_attributes
        rel_attrs = np.zeros((graph.n, a), dtype=np.float32)
        rel_indexed = np.zeros((graph.n, a), dtype=np.float32)
        tables_of = [dict(rel.tables) for rel in graph.relations]
        for r, rel in enumerate(graph.relations):
            delta = float(selectivity[r])
            if not 0.0 <= delta <= 1.0 or not np.isfinite(delta):
                raise ValueError(f"selectivity of {rel.alias!r} must lie in [0, 1], got {delta}")
            for table, column in _local_columns(rel.predicates, tables_of[r]):
                i = self._attribute(table, column, f"local predicate of {rel.alias!r}")
                rel_attrs[r, i] = max(rel_attrs[r, i], delta)
        edge_slots, edge_order = [], []
        for e in graph.edges:
            slot = np.zeros(a + len(COND_OPS), dtype=np.float32)
            attrs: list[int] = []
            where = f"join predicate between {graph.relations[e.left].alias!r} and {graph.relations[e.right].alias!r}"
            for r, table, column in _edge_columns(e, tables_of):
                i = self._attribute(table, column, where)
                rel_attrs[r, i] = max(rel_attrs[r, i], float(selectivity[r]))
                attrs.append(i)
            slot[attrs] = 1.0
            op = OP_INDEX[e.op]
            if op is not None:
                slot[a + op] = 1.0
            edge_slots.append(slot)
            edge_order.append((min(attrs, default=-1), max(attrs, default=-1)))
        base = np.array([rel.kind == "table" for rel in graph.relations])
        for r, rel in enumerate(graph.relations):
            if rel.kind == "table" and rel.table is not None:
                for hot in np.flatnonzero(rel_attrs[r]):
                    table, column = self.attributes[hot].split(".", 1)
                    if table == rel.table.lower() and (table, column) in self.schema.indexed:
                        rel_indexed[r, hot] = 1.0
        order = sorted(range(len(graph.edges)), key=lambda j: edge_order[j])
        return QueryEncoding(
            rel_attrs=rel_attrs,
            rel_indexed=rel_indexed,
            base=base,
            edge_masks=np.array([graph.edges[j].mask for j in order], dtype=np.int64),
            edge_slots=np.stack([edge_slots[j] for j in order]) if order else np.zeros((0, a + len(COND_OPS))),
            state=rel_attrs.max(axis=0) if graph.n else np.zeros(a, np.float32),
        )

    def candidates(
        self,
        enc: QueryEncoding,
        pairs: Sequence[tuple[int, int]],
        physical: Sequence[int] | None = None,
        cardinalities: Sequence[tuple[float, float, float]] | None = None,
    ) -> np.ndarray:
        """Candidate blocks for contractions (left mask, right mask): [K, action_dim], one row per pair.

        ``physical[k]`` is the index into PHYSICAL_OPS the cost model picks for pair k, and
        ``cardinalities[k]`` the estimated rows of (L, R, L join R); each is required exactly
        when its block is on.
        """
        if self.physical_block != (physical is not None):
            raise ValueError("physical operator labels must be given exactly when physical_block is on")
        if self.cardinality_block != (cardinalities is not None):
            raise ValueError("cardinalities must be given exactly when cardinality_block is on")
        lay = self.layout
        a, n_slots, width = lay.n_attributes, lay.n_slots, lay.slot_width
        k = len(pairs)
        out = np.zeros((k, lay.width), dtype=np.float32)
        if k == 0:
            return out
        lefts = np.array([p[0] for p in pairs], dtype=np.int64)
        rights = np.array([p[1] for p in pairs], dtype=np.int64)
        vertices = sorted({m for pair in pairs for m in pair})  # each vertex's vector once per call
        vectors = vertex_vectors(enc.rel_attrs, vertices)
        out[:, lay.left : lay.left + a] = vectors[np.searchsorted(vertices, lefts)]
        out[:, lay.right : lay.right + a] = vectors[np.searchsorted(vertices, rights)]
        row, rank, edge = cond_slots(enc, lefts, rights, n_slots)
        block = np.zeros((k, n_slots, width), dtype=np.float32)
        block[row, rank] = enc.edge_slots[edge]
        out[:, lay.cond : lay.cond + n_slots * width] = block.reshape(k, -1)
        if lay.physical is not None and physical is not None:
            out[np.arange(k), lay.physical + np.asarray(physical, dtype=np.int64)] = 1.0
        if lay.indexed is not None:
            usable, rel = indexed_rights(enc, rights)
            out[usable, lay.indexed : lay.indexed + a] = enc.rel_indexed[rel]
        if lay.cardinality is not None and cardinalities is not None:
            out[:, lay.cardinality : lay.cardinality + 3] = cardinality_values(cardinalities, k)
        return out


def max_predicates_of(graphs: Iterable[QueryGraph]) -> int:
    """N for a workload: the most join predicates between the two inputs of any cross-product-free join.

    Every csg-cmp pair is a possible contraction of some plan, so no plan of a
    workload query ever needs more than N V_cond slots (9 on JOB, against 28 edges
    in its largest query).
    """
    most = 1
    for graph in graphs:
        masks = [e.mask for e in graph.edges]
        for bucket in csg_cmp_pairs(graph.adjacency):
            for s1, s2 in bucket:
                most = max(most, sum(1 for m in masks if m & s1 and m & s2))
    return most


def cond_slots(
    enc: QueryEncoding, lefts: np.ndarray, rights: np.ndarray, n_slots: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(pair row, V_cond slot, edge) for every join predicate between each pair's inputs that gets a slot.

    An edge is binary, so touching both inputs means one end in each; edges are in slot order, and
    a pair with more than ``n_slots`` predicates keeps the first ones.
    """
    if not enc.edge_masks.size:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty, empty
    masks = enc.edge_masks[None, :]
    between = ((masks & lefts[:, None]) != 0) & ((masks & rights[:, None]) != 0)
    rank = np.cumsum(between, axis=1) - 1
    row, edge = np.nonzero(between & (rank < n_slots))
    return row, rank[row, edge], edge


def indexed_rights(enc: QueryEncoding, rights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(pair rows, relation) of the pairs whose right input is one base table: those get the index block."""
    single = (rights & (rights - 1)) == 0
    rel = np.where(single, np.log2(np.maximum(rights, 1)).astype(np.int64), 0)
    usable = np.flatnonzero(single & enc.base[rel])
    return usable, rel[usable]


def cardinality_values(cardinalities: Sequence[tuple[float, float, float]] | np.ndarray, k: int) -> np.ndarray:
    """The cardinality block's values: log10 of the rows of (L, R, L join R), scaled."""
    rows = np.asarray(cardinalities, dtype=np.float64).reshape(k, 3)
    out: np.ndarray = np.log10(np.maximum(rows, 1.0)) / CARDINALITY_SCALE
    return out


def vertex_vectors(rel_attrs: np.ndarray, vertices: Sequence[int]) -> np.ndarray:
    """[V, |A|]: per vertex mask, the element-wise max of its relations' rows, in one array operation.

    Entries are deltas in [0, 1], so zeroing the rows outside a vertex leaves its max unchanged.
    """
    shifts = np.arange(rel_attrs.shape[0], dtype=np.int64)
    member = ((np.asarray(vertices, dtype=np.int64)[:, None] >> shifts) & 1).astype(rel_attrs.dtype)
    out: np.ndarray = (member[:, :, None] * rel_attrs[None, :, :]).max(axis=1)
    return out


def _local_columns(predicates: Iterable[exp.Expr], tables: dict[str, str | None]) -> list[tuple[str, str]]:
    """(table, column) of every column a vertex's local predicates read, skipping derived tables."""
    out = []
    only = next(iter(tables.values())) if len(tables) == 1 else None
    for pred in predicates:
        for col in pred.find_all(exp.Column):
            table = tables.get(col.table) if col.table else only
            if table is not None:
                out.append((table, col.name))
    return out


def _edge_columns(edge: Edge, tables_of: list[dict[str, str | None]]) -> list[tuple[int, str, str]]:
    """(relation, table, column) for the columns of a join predicate that belong to base tables."""
    refs = (
        [(c.alias, c.column) for c in edge.columns]
        if edge.columns is not None
        else [c for c in (_column_ref(col) for col in edge.predicate.find_all(exp.Column)) if c is not None]
    )
    out = []
    for alias, column in refs:
        for r in (edge.left, edge.right):
            table = tables_of[r].get(alias)
            if table is not None:
                out.append((r, table, column))
    return out


def _column_ref(col: exp.Column) -> tuple[str, str] | None:
    return (col.table, col.name) if col.table else None
