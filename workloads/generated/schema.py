"""A seeded random user schema: tables in a random foreign-key topology, with mixed-case names.

rlqopt is judged on databases it has never seen, so this draws one the way an application grows
one: a few small lookup tables and some very large ones, each table referencing one to three tables
created before it. The first reference of each table grows a tree whose shape varies from a chain
(each table referencing the previous one) to a star (many referencing one hub); the others close
cycles in the join graph, so that a query often has several join paths. References always point
to earlier tables, so parents can be loaded before children on DuckDB, which checks each foreign
key on insert and cannot add one afterwards.

Names are what makes it a *user's* schema: camelCase and PascalCase, some created unquoted
(PostgreSQL stores ``userBadges`` as ``userbadges``, and a query may write it in any case), some
quoted (``"PostLinks"`` stays exact and must be quoted exactly). No two names of a table, nor two
tables, differ only in case, because DuckDB resolves identifiers case-insensitively either way.

The schema also holds every parameter of its data's distributions (skew exponents, correlations,
null shares), so that `data.generate` is a function of (schema, seed, scale) alone.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Literal

import numpy as np

from rlqopt.connectors.base import Dialect
from rlqopt.connectors.quoting import quote_ident
from rlqopt.workloads import loading
from rlqopt.workloads.generated import names
from rlqopt.workloads.imdb.sampling import choice, rng_for

SqlType = Literal["int", "bigint", "double", "text", "date", "boolean"]
# key: the primary key; ref: a foreign key; category: few values, Zipf-skewed; derived: determined by a
# category column of the same table; label: many values (a word and a number); count: a heavy-tailed
# integer; measure: a lognormal double; moment: a date; flag: a boolean.
ColumnKind = Literal["key", "ref", "category", "derived", "label", "count", "measure", "moment", "flag"]
Case = Literal["as_created", "lower", "upper"]

_TYPE_NAMES: dict[Dialect, dict[SqlType, str]] = {
    "postgres": {"int": "integer", "bigint": "bigint", "double": "double precision", "text": "text",
                 "date": "date", "boolean": "boolean"},
    "duckdb": {"int": "INTEGER", "bigint": "BIGINT", "double": "DOUBLE", "text": "VARCHAR", "date": "DATE",
               "boolean": "BOOLEAN"},
}  # fmt: skip

MIN_TABLES, MAX_TABLES = 5, 12
# Rows at scale 1 run from about 10^2.5 to 10^6.5, growing with a table's position (children are
# larger than the tables they reference, mostly).
LOG_ROWS = (2.5, 6.5)


@dataclass(frozen=True)
class Ident:
    """A table or column name as its CREATE statement spelled it."""

    text: str
    quoted: bool

    def ddl(self) -> str:
        return quote_ident(self.text) if self.quoted else self.text

    def catalog(self, dialect: Dialect) -> str:
        """The name the engine's catalog holds: PostgreSQL folds an unquoted name to lower case, DuckDB keeps it."""
        return self.text.lower() if dialect == "postgres" and not self.quoted else self.text

    def spelled(self, case: Case) -> str:
        """The name as a query writes it: a quoted name exactly, an unquoted one in any case."""
        if self.quoted:
            return quote_ident(self.text)
        return {"as_created": self.text, "lower": self.text.lower(), "upper": self.text.upper()}[case]

    @property
    def mixed_case(self) -> bool:
        return self.text.lower() != self.text and self.text.upper() != self.text


@dataclass(frozen=True)
class Column:
    name: Ident
    type: SqlType
    kind: ColumnKind
    null_frac: float = 0.0
    cardinality: int = 0  # category and derived: number of distinct values
    skew: float = 0.0  # category and label: Zipf exponent of the value frequencies; count: log-scale spread
    coupling: float = 0.0  # how strongly the value follows the row's latent popularity (0: not at all)
    source: str | None = None  # derived: the category column that determines it
    noise: float = 0.0  # derived: share of rows whose value is drawn at random instead


@dataclass(frozen=True)
class ForeignKey:
    column: str
    parent: str
    skew: float  # Zipf exponent of the fan-out over the parents' popularity order
    cap: float  # no parent gets more than about `cap` times the mean fan-out
    indexed: bool
    # Another foreign key of this table whose parent references `parent` too: with probability
    # `agreement` this column copies that parent's reference (an order item's customer is its order's
    # customer), so the cycle of the three tables joins far more rows than independent keys would.
    via: str | None = None
    agreement: float = 0.0


@dataclass(frozen=True)
class Table:
    name: Ident
    rows: int  # at scale 1
    columns: tuple[Column, ...]  # the key first, then the references, then the attributes
    foreign_keys: tuple[ForeignKey, ...]
    inherit: float  # correlation of a row's latent popularity with its first parent's

    @property
    def key(self) -> Column:
        return self.columns[0]

    def column(self, text: str) -> Column:
        return next(c for c in self.columns if c.name.text == text)

    def parent_of(self, fk_column: str) -> str:
        return next(fk.parent for fk in self.foreign_keys if fk.column == fk_column)

    def reference_to(self, parent: str) -> str:
        """The column of this table's (only) foreign key to `parent`."""
        return next(fk.column for fk in self.foreign_keys if fk.parent == parent)

    def rows_at(self, scale: float) -> int:
        return max(20, round(self.rows * scale))


@dataclass(frozen=True)
class Schema:
    seed: int
    tables: tuple[Table, ...]  # parents before children

    def table(self, text: str) -> Table:
        return self.tables[self.position(text)]

    def position(self, text: str) -> int:
        return next(i for i, t in enumerate(self.tables) if t.name.text == text)

    def ddl(self, dialect: Dialect) -> loading.Schema:
        """CREATE TABLE, key and index statements for `dialect`, keyed by the catalog names `loading.load` uses."""
        types = _TYPE_NAMES[dialect]
        creates, keys, indexes = {}, [], []
        for t in self.tables:
            cols = ",\n    ".join(
                f"{c.name.ddl()} {types[c.type]}{' NOT NULL' if c.kind == 'key' else ''}" for c in t.columns
            )
            creates[t.name.catalog(dialect)] = f"CREATE TABLE {t.name.ddl()} (\n    {cols}\n)"
            keys.append(f"ALTER TABLE {t.name.ddl()} ADD PRIMARY KEY ({t.key.name.ddl()})")
            for fk in t.foreign_keys:
                parent = self.table(fk.parent)
                column = t.column(fk.column).name
                keys.append(
                    f"ALTER TABLE {t.name.ddl()} ADD FOREIGN KEY ({column.ddl()}) "
                    f"REFERENCES {parent.name.ddl()} ({parent.key.name.ddl()})"
                )
                if fk.indexed:
                    index = quote_ident(f"{t.name.text.lower()}_{column.text.lower()}_idx")
                    indexes.append(f"CREATE INDEX {index} ON {t.name.ddl()} ({column.ddl()})")
        return loading.Schema(creates, keys, indexes)


# -- drawing a schema -----------------------------------------------------------


def _styled(words: list[str], pascal: bool) -> str:
    """camelCase or PascalCase of `words`; a single word is always PascalCase, so every name is mixed case."""
    text = "".join(w[0].upper() + w[1:] for w in words)
    return text if pascal or len(words) == 1 else text[0].lower() + text[1:]


def _parents(rng: np.random.Generator, n: int) -> list[list[int]]:
    """For each table, the earlier tables it references: a tree's edge first, then up to two more."""
    out: list[list[int]] = [[]]
    children = [0] * n
    for i in range(1, n):
        mode = rng.random()
        if mode < 0.35:
            first = i - 1  # a chain
        elif mode < 0.65:
            first = int(np.argmax(children[:i]))  # a star around the busiest table so far
        else:
            first = int(rng.integers(i))
        extra = min(i - 1, int(choice(rng, [0.55, 0.33, 0.12], 1)[0]))
        others = [j for j in range(i) if j != first]
        chosen = [first, *(int(j) for j in rng.choice(others, size=extra, replace=False))]
        for j in chosen:
            children[j] += 1
        out.append(chosen)
    return out


_KINDS: dict[ColumnKind, float] = {
    "category": 0.15, "derived": 0.15, "label": 0.15, "count": 0.2, "measure": 0.15, "moment": 0.12, "flag": 0.08,
}  # fmt: skip
_POOLS: dict[ColumnKind, tuple[str, ...]] = {
    "category": names.CATEGORY_NAMES, "label": names.LABEL_NAMES, "count": names.COUNT_NAMES,
    "measure": names.MEASURE_NAMES, "moment": names.MOMENT_NAMES, "flag": names.FLAG_NAMES,
}  # fmt: skip


def _attributes(rng: np.random.Generator, quoted_share: float) -> list[Column]:
    """Two to five attribute columns: a category column first (it drives the others), then a random mix."""
    kinds: list[ColumnKind] = ["category"]
    kind_names = list(_KINDS)
    kinds += [kind_names[k] for k in choice(rng, _KINDS, int(rng.integers(1, 5)))]
    used: set[str] = set()
    out: list[Column] = []
    for kind in kinds:
        categories = [c for c in out if c.kind == "category"]
        if kind == "derived":
            source = categories[int(rng.integers(len(categories)))]
            text = source.name.text + names.DERIVED_SUFFIXES[int(rng.integers(len(names.DERIVED_SUFFIXES)))]
        else:
            pool = [p for p in _POOLS[kind] if p.lower() not in used]
            text = pool[int(rng.integers(len(pool)))]
        if text.lower() in used:
            continue
        used.add(text.lower())
        name = Ident(text, bool(rng.random() < quoted_share))
        null_frac = 0.0 if rng.random() < 0.6 else float(rng.uniform(0.01, 0.12))
        coupling = float(rng.uniform(0.0, 2.5))
        if kind == "category":
            sql_type: SqlType = "int" if rng.random() < 0.25 else "text"
            cardinality = round(10 ** rng.uniform(0.7, 1.7))
            out.append(Column(name, sql_type, kind, null_frac if out else 0.0, cardinality,
                              float(rng.uniform(0.3, 2.0)), coupling))  # fmt: skip
        elif kind == "derived":
            cardinality = max(2, int(source.cardinality * rng.uniform(0.15, 0.6)))
            out.append(Column(name, source.type, kind, null_frac, cardinality, source=source.name.text,
                              noise=float(rng.uniform(0.0, 0.1))))  # fmt: skip
        elif kind == "label":
            out.append(Column(name, "text", kind, null_frac, skew=float(rng.uniform(0.5, 1.5)), coupling=coupling))
        elif kind == "count":
            sql_type = "bigint" if rng.random() < 0.4 else "int"
            out.append(Column(name, sql_type, kind, null_frac, skew=float(rng.uniform(0.5, 1.5)), coupling=coupling))
        elif kind == "measure":
            out.append(Column(name, "double", kind, null_frac, coupling=coupling))
        elif kind == "moment":
            out.append(Column(name, "date", kind, null_frac, coupling=coupling))
        else:
            out.append(Column(name, "boolean", kind, null_frac, coupling=coupling))
    return out


def _ensure_both_foldings(rng: np.random.Generator, tables: list[Table]) -> list[Table]:
    """Make sure a quoted and an unquoted mixed-case table, and such columns, are all present."""
    for want in (True, False):
        if not any(t.name.quoted == want for t in tables):
            i = int(rng.integers(len(tables)))
            tables[i] = replace(tables[i], name=replace(tables[i].name, quoted=want))
        mixed = [(i, j) for i, t in enumerate(tables) for j, c in enumerate(t.columns) if c.name.mixed_case]
        if not any(tables[i].columns[j].name.quoted == want for i, j in mixed):
            i, j = mixed[int(rng.integers(len(mixed)))]
            cols = list(tables[i].columns)
            cols[j] = replace(cols[j], name=replace(cols[j].name, quoted=want))
            tables[i] = replace(tables[i], columns=tuple(cols))
    return tables


def random_schema(seed: int, tables: int | None = None) -> Schema:
    """A schema of `tables` tables (default: 5 to 12, drawn from `seed`)."""
    rng = rng_for(seed, "schema")
    n = int(rng.integers(MIN_TABLES, MAX_TABLES + 1)) if tables is None else tables
    if not 3 <= n <= len(names.ENTITIES):  # a query joins at least three tables
        raise ValueError(f"tables must be between 3 and {len(names.ENTITIES)}, got {n}")
    entities = [names.ENTITIES[i] for i in rng.choice(len(names.ENTITIES), size=n, replace=False)]
    log_rows = np.clip(np.linspace(*LOG_ROWS, n) + rng.normal(0, 0.3, n), LOG_ROWS[0] - 0.1, LOG_ROWS[1])
    parents = _parents(rng, n)
    quoted_share = float(rng.uniform(0.25, 0.6))
    out: list[Table] = []
    by_name: dict[str, Table] = {}
    for i, (singular, plural) in enumerate(entities):
        pascal = bool(rng.random() < 0.5)
        words = [plural]
        if parents[i] and rng.random() < 0.35:  # named after what it belongs to: userBadges
            words = [entities[parents[i][0]][0], plural]
        name = Ident(_styled(words, pascal), bool(rng.random() < quoted_share))
        key_text = "id" if rng.random() < 0.5 else _styled([singular, "id"], pascal)
        key_type: SqlType = "bigint" if log_rows[i] > 6 or rng.random() < 0.2 else "int"
        columns = [Column(Ident(key_text, bool(rng.random() < quoted_share)), key_type, "key")]
        fks: list[ForeignKey] = []
        for j in parents[i]:
            parent = out[j]
            text = _styled([entities[j][0], "id"], pascal)
            null_frac = 0.0 if rng.random() < 0.8 else float(rng.uniform(0.01, 0.06))
            columns.append(Column(Ident(text, bool(rng.random() < quoted_share)), parent.key.type, "ref", null_frac))
            fks.append(ForeignKey(text, parent.name.text, float(rng.uniform(0.2, 1.6)),
                                  float(10 ** rng.uniform(1.0, 2.5)), bool(rng.random() < 0.5)))  # fmt: skip
        for k, fk in enumerate(fks):  # a reference another one implies: the cycle child -> b -> a <- child
            via = [v for v in fks if any(p.parent == fk.parent for p in by_name[v.parent].foreign_keys)]
            if via:
                fks[k] = replace(fk, via=via[0].column, agreement=float(rng.uniform(0.5, 0.95)))
        taken = {c.name.text.lower() for c in columns}
        columns += [c for c in _attributes(rng, quoted_share) if c.name.text.lower() not in taken]
        rows = round(10 ** log_rows[i])
        out.append(Table(name, rows, tuple(columns), tuple(fks), float(rng.uniform(0.4, 0.9))))
        by_name[name.text] = out[-1]
    return Schema(seed, tuple(_ensure_both_foldings(rng, out)))
