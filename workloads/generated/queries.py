"""Seeded join-query templates over a generated schema, instantiated with literals drawn from its data.

A template is a connected set of 3 to 10 tables grown along foreign keys (with the schema's other
keys among them kept most of the time, so some queries join around a cycle), local predicates on
its attribute columns, and an output: JOB's ``MIN(...)`` columns, a ``count(*)``, or a GROUP BY on a
category column. Each template is drawn once and instantiated several times, as JOB's 1a, 1b, 1c:
the literals come from the data itself (an equality on a value as common as a random row's, or on
a rare one; IN-lists; ranges between two rows' values; LIKE on a label's word), so every predicate
selects rows on its own, and an instance is kept only when its joins yield at least one row and at
most `ROW_SHARE` of its largest table (`counting`), so that no query is empty and a good plan stays
cheap.

Queries refer to tables and columns as a user would: a quoted name exactly as created, an unquoted
one in the template's own case (as created, all lower or all upper case). Half the templates use
explicit ``JOIN ... ON`` in the order the tables were grown, half a comma list with the join
predicates in WHERE. The SQL is standard and runs unchanged on PostgreSQL and DuckDB.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from rlqopt.connectors.quoting import quote_literal
from rlqopt.workloads.generated import names
from rlqopt.workloads.generated.counting import Reference, cycle_rows, tree_rows
from rlqopt.workloads.generated.schema import Case, Column, ColumnKind, Schema
from rlqopt.workloads.imdb.sampling import choice, rng_for

FilterKind = Literal["eq", "eq_rare", "in", "range", "like"]
Output = Literal["min", "count", "group"]

MAX_RELATIONS = 10
ROW_SHARE = 0.2  # an instance's joins may yield at most this share of its largest table's rows (or 1000)
_TRIES = 8  # literal draws per instance before its template is given up (most that need more never succeed)

_FILTERS: dict[ColumnKind, dict[FilterKind, float]] = {
    "category": {"eq": 0.45, "eq_rare": 0.25, "in": 0.3},
    "derived": {"eq": 0.45, "eq_rare": 0.25, "in": 0.3},
    "label": {"like": 1.0},
    "count": {"range": 0.75, "eq": 0.25},
    "measure": {"range": 1.0},
    "moment": {"range": 1.0},
    "flag": {"eq": 1.0},
}
_CASES: dict[Case, float] = {"as_created": 0.6, "lower": 0.25, "upper": 0.15}
_OUTPUTS: tuple[Output, ...] = ("min", "count", "group")


@dataclass(frozen=True)
class Relation:
    alias: str
    table: str


@dataclass(frozen=True)
class JoinEdge:
    child: str  # alias of the table holding the foreign key
    column: str  # the foreign-key column
    parent: str  # alias of the referenced table (joined on its primary key)
    tree: bool  # False for an edge that closes a cycle


@dataclass(frozen=True)
class FilterShape:
    alias: str
    column: str
    kind: FilterKind


@dataclass(frozen=True)
class Template:
    number: int
    relations: tuple[Relation, ...]  # in the order they were grown: each joins one before it
    edges: tuple[JoinEdge, ...]
    filters: tuple[FilterShape, ...]
    output: Output
    outputs: tuple[tuple[str, str], ...]  # (alias, column) under MIN
    group_by: tuple[str, str] | None
    explicit: bool
    case: Case


@dataclass(frozen=True)
class Condition:
    shape: FilterShape
    values: tuple[Any, ...]  # eq: one value; in: several; range: (low, high); like: the pattern


@dataclass(frozen=True)
class GeneratedQuery:
    name: str  # "<template><letter>", as JOB names its queries: 3a, 3b, 3c
    template: int
    sql: str  # as the template writes it: explicit JOINs or a comma list
    comma_sql: str  # the same query with a comma list (what workloads.job.orders.join_graph reads)
    join_rows: int  # rows the joins and filters yield before the output (counted from the data)
    cyclic: bool  # whether its join graph has a cycle


# -- templates --------------------------------------------------------------------


def _alias(table: str, taken: set[str]) -> str:
    """Lower-case initials of the name's words (userBadges -> ub), numbered when taken or a keyword."""
    stem = "".join(w[0] for w in re.findall(r"[A-Z]?[a-z]+", table)).lower() or "t"
    alias, n = stem, 1
    while alias in taken or alias in names.RESERVED:
        n += 1
        alias = f"{stem}{n}"
    return alias


def _template(rng: np.random.Generator, schema: Schema, number: int, max_relations: int) -> Template:
    links = [(t.name.text, fk.column, fk.parent) for t in schema.tables for fk in t.foreign_keys]
    size = int(rng.integers(3, min(max_relations, len(schema.tables)) + 1))
    start = schema.tables[int(rng.integers(len(schema.tables)))].name.text
    grown, tree = [start], []
    while len(grown) < size:
        frontier = [link for link in links if (link[0] in grown) != (link[2] in grown)]
        link = frontier[int(rng.integers(len(frontier)))]
        grown.append(link[2] if link[0] in grown else link[0])
        tree.append(link)
    closing = [link for link in links if link[0] in grown and link[2] in grown and link not in tree]
    closing = [link for link in closing if rng.random() < 0.7]
    taken: set[str] = set()
    alias = {}
    for table in grown:
        alias[table] = _alias(table, taken)
        taken.add(alias[table])
    relations = tuple(Relation(alias[t], t) for t in grown)
    edges = tuple(JoinEdge(alias[child], column, alias[parent], (child, column, parent) in tree)
                  for child, column, parent in tree + closing)  # fmt: skip

    def attributes(table: str, kinds: set[str] | None = None) -> list[Column]:
        return [c for c in schema.table(table).columns if c.kind in (kinds or _FILTERS)]

    filters: list[FilterShape] = []
    for rel in relations:
        columns = attributes(rel.table)
        count = int(choice(rng, [0.5, 0.4, 0.1], 1)[0])
        for i in rng.choice(len(columns), size=min(count, len(columns)), replace=False):
            kinds = _FILTERS[columns[int(i)].kind]
            kind = list(kinds)[int(choice(rng, kinds, 1)[0])]
            filters.append(FilterShape(rel.alias, columns[int(i)].name.text, kind))
    if not filters:
        rel = relations[int(rng.integers(len(relations)))]
        column = attributes(rel.table, {"category"})[0]
        filters.append(FilterShape(rel.alias, column.name.text, "eq"))
    output = _OUTPUTS[int(choice(rng, [0.6, 0.2, 0.2], 1)[0])]
    shown = {"category", "derived", "label", "count", "measure", "moment", "key"}
    candidates = [(r.alias, c.name.text) for r in relations for c in attributes(r.table, shown)]
    picks = rng.choice(len(candidates), size=min(len(candidates), int(rng.integers(1, 4))), replace=False)
    outputs = tuple(candidates[int(i)] for i in picks) if output != "count" else ()
    group_by = None
    if output == "group":
        rel = relations[int(rng.integers(len(relations)))]
        group_by = (rel.alias, attributes(rel.table, {"category"})[0].name.text)
        outputs = tuple(o for o in outputs if o != group_by)[:1]
    case: Case = list(_CASES)[int(choice(rng, _CASES, 1)[0])]
    return Template(number, relations, edges, tuple(filters), output, outputs, group_by, bool(rng.random() < 0.5), case)


# -- literals -----------------------------------------------------------------------


class _Columns:
    """The generated tables' columns, each converted once however many literals and counts are drawn from it."""

    def __init__(self, schema: Schema, data: dict[str, pa.Table]) -> None:
        self._schema, self._data = schema, data
        self._values: dict[tuple[str, str], pa.Array] = {}
        self._non_null: dict[tuple[str, str], pa.Array] = {}
        self._rare: dict[tuple[str, str], pa.Array] = {}
        self._parent_rows: dict[tuple[str, str], np.ndarray] = {}

    def rows(self, table: str) -> int:
        return int(self._data[table].num_rows)

    def values(self, table: str, column: str) -> pa.Array:
        if (table, column) not in self._values:
            name = self._schema.table(table).column(column).name.catalog("postgres")
            self._values[table, column] = self._data[table][name].combine_chunks()
        return self._values[table, column]

    def non_null(self, table: str, column: str) -> pa.Array:
        if (table, column) not in self._non_null:
            valid = self.values(table, column).drop_null()
            if len(valid) == 0:
                raise ValueError(f"column {table}.{column} holds only NULLs")
            self._non_null[table, column] = valid
        return self._non_null[table, column]

    def rare(self, table: str, column: str) -> pa.Array:
        """The rarer half of the column's distinct values."""
        if (table, column) not in self._rare:
            counts = pc.value_counts(self.non_null(table, column))
            order = np.argsort(counts.field("counts").to_numpy(), kind="stable")
            self._rare[table, column] = counts.field("values").take(pa.array(order[: max(1, len(order) // 2)]))
        return self._rare[table, column]

    def parent_rows(self, table: str, column: str) -> np.ndarray:
        """Per row, the 0-based row its foreign key `column` references (keys are 1..n), -1 for NULL."""
        if (table, column) not in self._parent_rows:
            keys = self.values(table, column).fill_null(0).to_numpy().astype(np.int64)
            self._parent_rows[table, column] = keys - 1
        return self._parent_rows[table, column]


def _condition(rng: np.random.Generator, shape: FilterShape, table: str, columns: _Columns) -> Condition:
    valid = columns.non_null(table, shape.column)

    def row_value() -> Any:
        return valid[int(rng.integers(len(valid)))].as_py()

    if shape.kind == "eq":
        return Condition(shape, (row_value(),))
    if shape.kind == "eq_rare":
        rare = columns.rare(table, shape.column)
        return Condition(shape, (rare[int(rng.integers(len(rare)))].as_py(),))
    if shape.kind == "in":
        picked = list(dict.fromkeys(row_value() for _ in range(int(rng.integers(2, 6)))))
        return Condition(shape, tuple(picked))
    if shape.kind == "range":
        low, high = sorted([row_value(), row_value()])
        return Condition(shape, (low, high))
    word = re.match(r"[a-z]+", row_value())
    assert word is not None  # labels are a word and a number
    return Condition(shape, (f"{word[0]}%" if rng.random() < 0.5 else f"%{word[0]}{rng.integers(1, 10)}%",))


def _mask(condition: Condition, values: pa.Array) -> np.ndarray:
    """The rows `condition` keeps, by SQL's rules (NULL is never kept)."""
    kind, literal = condition.shape.kind, condition.values
    if kind in ("eq", "eq_rare"):
        kept = pc.equal(values, pa.scalar(literal[0], values.type))
    elif kind == "in":
        kept = pc.is_in(values, value_set=pa.array(literal, values.type))
    elif kind == "range":
        low, high = (pa.scalar(v, values.type) for v in literal)
        kept = pc.and_(pc.greater_equal(values, low), pc.less_equal(values, high))
    else:
        kept = pc.match_like(values, literal[0])
    return np.asarray(pc.fill_null(kept, False).to_numpy(zero_copy_only=False))


# -- rendering ----------------------------------------------------------------------


def _render(schema: Schema, template: Template, conditions: list[Condition], explicit: bool) -> str:
    table_of = {r.alias: schema.table(r.table) for r in template.relations}

    def column(alias: str, text: str) -> str:
        return f"{alias}.{table_of[alias].column(text).name.spelled(template.case)}"

    def source(rel: Relation) -> str:
        return f"{table_of[rel.alias].name.spelled(template.case)} AS {rel.alias}"

    def join(edge: JoinEdge) -> str:
        return f"{column(edge.child, edge.column)} = {column(edge.parent, table_of[edge.parent].key.name.text)}"

    def predicate(c: Condition) -> str:
        target = column(c.shape.alias, c.shape.column)
        if c.shape.kind in ("eq", "eq_rare"):
            return f"{target} = {quote_literal(c.values[0])}"
        if c.shape.kind == "in":
            return f"{target} IN ({', '.join(quote_literal(v) for v in c.values)})"
        if c.shape.kind == "range":
            return f"{target} BETWEEN {quote_literal(c.values[0])} AND {quote_literal(c.values[1])}"
        return f"{target} LIKE {quote_literal(c.values[0])}"

    outputs = [f"MIN({column(a, c)}) AS {a}_{c.lower()}" for a, c in template.outputs]
    if template.output == "count":
        select = ["count(*)"]
    elif template.output == "group":
        assert template.group_by is not None
        select = [column(*template.group_by), "count(*) AS row_count", *outputs]
    else:
        select = outputs
    filters = [predicate(c) for c in conditions]
    if explicit:
        placed = {template.relations[0].alias}
        parts = [f"FROM {source(template.relations[0])}"]
        for rel in template.relations[1:]:
            placed.add(rel.alias)
            on = [join(e) for e in template.edges if {e.child, e.parent} <= placed and rel.alias in (e.child, e.parent)]
            parts.append(f"JOIN {source(rel)} ON {' AND '.join(on)}")
        where = filters
    else:
        parts = [f"FROM {', '.join(source(r) for r in template.relations)}"]
        where = [join(e) for e in template.edges] + filters
    text = f"SELECT {', '.join(select)}\n" + "\n".join(parts) + "\nWHERE " + "\n  AND ".join(where)
    if template.group_by is not None:
        text += f"\nGROUP BY {column(*template.group_by)}"
    return text


# -- instances ----------------------------------------------------------------------


def _instance(
    rng: np.random.Generator, template: Template, columns: _Columns
) -> tuple[list[Condition], int] | None:
    """Literals for `template` whose joins yield between 1 and the row bound, or None after `_TRIES` draws."""
    table_of = {r.alias: r.table for r in template.relations}

    def reference(e: JoinEdge) -> Reference:
        parent_rows = columns.parent_rows(table_of[e.child], e.column)
        return Reference(e.child, e.parent, parent_rows, columns.rows(table_of[e.parent]))

    tree = [reference(e) for e in template.edges if e.tree]
    closing = [reference(e) for e in template.edges if not e.tree]
    bound = max(1000.0, ROW_SHARE * max(columns.rows(t) for t in table_of.values()))
    for _ in range(_TRIES):
        conditions = [_condition(rng, f, table_of[f.alias], columns) for f in template.filters]
        weights = {r.alias: np.ones(columns.rows(r.table)) for r in template.relations}
        for c in conditions:
            weights[c.shape.alias] *= _mask(c, columns.values(table_of[c.shape.alias], c.shape.column))
        rows = tree_rows(weights, tree)
        if 1 <= rows <= bound and closing:
            rows = cycle_rows(weights, tree, closing)
        if 1 <= rows <= bound:
            return conditions, round(rows)
    return None


def generate_queries(
    schema: Schema,
    data: dict[str, pa.Table],
    seed: int,
    *,
    templates: int = 14,
    per_template: int = 3,
    max_relations: int = MAX_RELATIONS,
) -> dict[str, GeneratedQuery]:
    """`templates` templates of `per_template` distinct instances each, by name ("1a", "1b", ..., "14c").

    `data` is the generated tables by table name (`data.generate` or the Parquet files read back).
    A template that cannot be instantiated within the row bound is replaced by a fresh draw.
    """
    rng = rng_for(seed, "queries")
    columns = _Columns(schema, data)
    out: dict[str, GeneratedQuery] = {}
    attempts = 0
    number = 1
    while number <= templates:
        attempts += 1
        if attempts > 20 * templates:
            raise ValueError(f"could not draw {templates} templates within the row bound on this schema")
        template = _template(rng, schema, number, max_relations)
        drawn: dict[str, GeneratedQuery] = {}
        for _ in range(per_template * 3):
            found = _instance(rng, template, columns)
            if found is None:
                break
            conditions, rows = found
            sql = _render(schema, template, conditions, template.explicit)
            if any(q.sql == sql for q in drawn.values()):
                continue
            name = f"{number}{chr(ord('a') + len(drawn))}"
            cyclic = not all(e.tree for e in template.edges)
            drawn[name] = GeneratedQuery(name, number, sql, _render(schema, template, conditions, False), rows, cyclic)
            if len(drawn) == per_template:
                break
        if len(drawn) == per_template:
            out.update(drawn)
            number += 1
    return out
