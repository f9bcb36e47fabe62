"""Names bound as each engine binds them, on a generated mixed-case schema, end to end on both engines.

Each seed draws a five-table schema whose tables and columns are created unquoted in mixed case
(PostgreSQL stores ``userBadges`` as ``userbadges``) or quoted in mixed case (``"PostLinks"`` stays
exact), then multi-join queries that spell every reference one of the ways a user would: as created,
in lower or upper case, quoted as the engine stores it, through an alias or the table's own name,
qualified or not. Every query must be rewritten, and the rewrite must return the original's rows.
"""

from __future__ import annotations

import random
from collections.abc import Iterator
from dataclasses import dataclass

import pytest
import sqlglot
from sqlglot import exp

from rlqopt.connectors import Connector, quote_ident
from rlqopt.connectors.base import Dialect
from rlqopt.connectors.duckdb import DuckDBConnector
from rlqopt.connectors.identifiers import Names, fold
from rlqopt.connectors.pg_databases import scratch_database
from rlqopt.connectors.postgres import PostgresConnector
from rlqopt.optimizer.api import plan_query
from rlqopt.optimizer.catalog import Catalog
from rlqopt.optimizer.featurize import Schema
from rlqopt.optimizer.rewrite import find_blocks
from tests.test_optimizer_rewrite import assert_same_result

WORDS = ["user", "badge", "post", "link", "vote", "comment", "tag", "owner", "score", "history", "account", "event"]
N_TABLES = 5


@dataclass(frozen=True)
class Ident:
    """A name as its CREATE statement spelled it."""

    text: str
    quoted: bool

    def ddl(self) -> str:
        return quote_ident(self.text) if self.quoted else self.text

    def stored(self, dialect: Dialect) -> str:
        return self.text.lower() if dialect == "postgres" and not self.quoted else self.text

    def spellings(self, dialect: Dialect) -> list[str]:
        """Every way a query may write a reference to it on `dialect`."""
        quoted_stored = quote_ident(self.stored(dialect))
        if self.quoted:  # exact on PostgreSQL; DuckDB ignores case, quoted or not
            return [quoted_stored] if dialect == "postgres" else [quoted_stored, self.text.upper(), self.text.lower()]
        return [self.text, self.text.lower(), self.text.upper(), quoted_stored]


@dataclass(frozen=True)
class Table:
    name: Ident
    key: Ident
    parent: int | None  # the table its `ref` column references
    ref: Ident | None
    attrs: tuple[Ident, Ident]


def _mixed_name(rng: random.Random, used: set[str]) -> str:
    """A camelCase or PascalCase name of two or three words, unique ignoring case."""
    while True:
        words = rng.sample(WORDS, rng.choice([2, 3]))
        text = words[0] + "".join(w.capitalize() for w in words[1:])
        if rng.random() < 0.5:
            text = text[0].upper() + text[1:]
        if text.lower() not in used:
            used.add(text.lower())
            return text


def _ident(rng: random.Random, used: set[str], quoted: bool | None = None) -> Ident:
    return Ident(_mixed_name(rng, used), rng.random() < 0.5 if quoted is None else quoted)


def schema(seed: int) -> list[Table]:
    """Five tables in a random foreign-key tree; the first two are created unquoted and quoted."""
    rng = random.Random(seed)
    used: set[str] = set()
    tables = []
    for i in range(N_TABLES):
        parent = rng.randrange(i) if i else None
        quoted = [False, True][i] if i < 2 else None
        tables.append(
            Table(
                name=_ident(rng, used, quoted),
                key=_ident(rng, used, quoted),
                parent=parent,
                ref=_ident(rng, used) if parent is not None else None,
                attrs=(_ident(rng, used), _ident(rng, used)),
            )
        )
    return tables


def create(conn: Connector, tables: list[Table], seed: int) -> None:
    rng = random.Random(seed + 1000)
    for i, t in enumerate(tables):
        cols = [f"{t.key.ddl()} integer PRIMARY KEY"]
        if t.ref is not None:
            cols.append(f"{t.ref.ddl()} integer")
        cols += [f"{a.ddl()} integer" for a in t.attrs]
        conn.execute(f"CREATE TABLE {t.name.ddl()} ({', '.join(cols)})")
        n, parent_rows = 30 * (i + 1), 30 * ((t.parent or 0) + 1)
        rows = []
        for k in range(1, n + 1):
            ref = [None if rng.random() < 0.1 else rng.randint(1, parent_rows)] if t.ref is not None else []
            rows.append((k, *ref, *(None if rng.random() < 0.1 else rng.randint(0, 9) for _ in t.attrs)))
        names = [c.stored(conn.dialect) for c in (t.key, *([t.ref] if t.ref else []), *t.attrs)]
        conn.copy_in(t.name.stored(conn.dialect), names, rows)
        if conn.dialect == "postgres":
            conn.execute(f"ANALYZE {t.name.ddl()}")


def _subtree(rng: random.Random, tables: list[Table], size: int) -> list[int]:
    """A connected set of `size` tables of the foreign-key tree."""
    chosen = [rng.randrange(len(tables))]
    while len(chosen) < size:
        edges = [
            j
            for j, t in enumerate(tables)
            if j not in chosen and (t.parent in chosen or any(tables[c].parent == j for c in chosen))
        ]
        chosen.append(rng.choice(edges))
    return chosen


@dataclass
class _Query:
    """One query being drawn: its tables, and the alias each goes by (None: the table's own name)."""

    rng: random.Random
    dialect: Dialect
    tables: list[Table]
    by: dict[int, Ident | None]

    def ref(self, j: int, col: Ident, qualify: bool) -> str:
        """A reference to column `col` of table `j`; column names are unique, so any may go unqualified."""
        column = self.rng.choice(col.spellings(self.dialect))
        if not qualify:
            return column
        qualifier = self.by[j] or self.tables[j].name
        return f"{self.rng.choice(qualifier.spellings(self.dialect))}.{column}"

    def sql(self) -> str:
        rng, tables = self.rng, self.tables
        chosen = list(self.by)
        items = [
            rng.choice(tables[j].name.spellings(self.dialect)) + (f" AS {alias.ddl()}" if (alias := self.by[j]) else "")
            for j in chosen
        ]
        preds = [
            f"{self.ref(j, t.ref, rng.random() < 0.7)} = {self.ref(t.parent, tables[t.parent].key, rng.random() < 0.7)}"
            for j in chosen
            if (t := tables[j]).parent in chosen and t.ref is not None and t.parent is not None
        ]
        j = rng.choice(chosen)
        preds.append(f"{self.ref(j, tables[j].attrs[0], rng.random() < 0.5)} < {rng.randint(3, 9)}")
        select = [self.ref(j, tables[j].attrs[1], rng.random() < 0.5) for j in chosen]
        select.append(self.ref(chosen[0], tables[chosen[0]].key, True))
        return f"SELECT {', '.join(select)} FROM {', '.join(items)} WHERE {' AND '.join(preds)}"


def queries(tables: list[Table], dialect: Dialect, seed: int, count: int = 10) -> list[str]:
    """Multi-join queries over `tables`, every reference spelled one of the ways the engine accepts."""
    rng = random.Random(seed + 2000)
    used = {i.text.lower() for t in tables for i in (t.name, t.key, t.ref, *t.attrs) if i is not None}
    out = []
    for _ in range(count):
        chosen = _subtree(rng, tables, rng.randint(3, N_TABLES))
        # Each table goes by an alias (unquoted or quoted, in mixed case) or by its own name.
        by = {j: _ident(rng, used) if rng.random() < 0.7 else None for j in chosen}
        out.append(_Query(rng, dialect, tables, by).sql())
    return out


@pytest.fixture(params=["postgres", "duckdb"])
def engine(request: pytest.FixtureRequest, pg_server_dsn: str) -> Iterator[Connector]:
    """A connector to a database of its own, so generated names never meet another test's tables."""
    if request.param == "duckdb":
        with DuckDBConnector(":memory:") as duck:
            yield duck
        return
    with scratch_database(pg_server_dsn, "ident") as dsn, PostgresConnector(dsn, max_size=2) as pg:
        yield pg


def test_fold_and_names_follow_each_engine() -> None:
    assert fold("userBadges", quoted=False) == "userbadges"
    assert fold("UserBadges", quoted=True) == "UserBadges"
    assert fold("Äb", quoted=False) == "Äb"  # neither engine folds non-ASCII letters
    pg, duck = Names("postgres", ["userbadges", "PostLinks"]), Names("duckdb", ["userBadges", "PostLinks"])
    assert pg.find("USERBADGES", quoted=False) == "userbadges"
    assert pg.find("userBadges", quoted=True) is None
    assert pg.find("postlinks", quoted=False) is None
    assert duck.find("USERBADGES", quoted=True) == duck.find("userbadges", quoted=False) == "userBadges"
    assert duck.find("postLINKS", quoted=True) == "PostLinks"
    assert Names("duckdb", ["a", "A"]).find("a") is None  # ambiguous: the engine would refuse it


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_every_mixed_case_query_is_rewritten_and_returns_the_original_rows(engine: Connector, seed: int) -> None:
    tables = schema(seed)
    assert any(not t.name.quoted for t in tables) and any(t.name.quoted for t in tables)
    create(engine, tables, seed)
    for sql in queries(tables, engine.dialect, seed):
        original = engine.fetch(sql).rows
        assert original, sql  # the joins must produce rows, or equality would prove nothing
        for enumerator in ("dpccp", "right_deep"):
            rw = plan_query(sql, dialect=engine.dialect, connector=engine, enumerator=enumerator)
            assert rw.changed, (sql, rw.reason)
            assert_same_result(original, engine.run_with_join_order(rw.sql).rows, ordered=False)
            written = sqlglot.parse_one(sql, read=engine.dialect).find_all(exp.Identifier)
            quoted = {i.sql(engine.dialect) for i in written if i.quoted}
            assert all(q in rw.sql for q in quoted), rw.sql  # quoted names survive the rewrite exactly


def test_graph_and_catalog_carry_stored_names(engine: Connector) -> None:
    tables = schema(4)
    create(engine, tables, 4)
    dialect = engine.dialect
    catalog = Catalog(engine)
    for sql in queries(tables, dialect, 4, count=4):
        (found, *_) = find_blocks(sqlglot.parse_one(sql, read=dialect), catalog.columns)
        assert found.block is not None, found.reason
        graph = found.block.graph
        stored = {t.name.stored(dialect): t for t in tables}
        for rel in graph.relations:
            assert rel.table in stored  # the name the engine stores, however the query spelled it
        for e in graph.edges:
            assert e.columns is not None
            for col in e.columns:
                table = stored[graph.relations[graph.index(col.alias)].table or ""]
                assert col.column in {c.stored(dialect) for c in (table.key, table.ref) if c is not None}
                if col.column == table.key.stored(dialect):
                    assert col.column in catalog.indexed(table.name.stored(dialect))  # primary keys are indexed
    schema_ = Schema.from_catalog(engine.tables(), catalog)
    assert sorted(schema_.columns) == sorted(t.name.text.lower() for t in tables)


def test_an_unquoted_mixed_case_name_plans_on_postgres(pg_server_dsn: str) -> None:
    """The reported case: created unquoted, PostgreSQL stores `userbadges`, the query writes `userBadges`."""
    with scratch_database(pg_server_dsn, "ident") as dsn, PostgresConnector(dsn, max_size=2) as pg:
        pg.execute('CREATE TABLE userBadges (userId integer, "badgeId" integer)')
        pg.execute('CREATE TABLE "Badges" (id integer PRIMARY KEY, "Name" text)')
        pg.execute("CREATE TABLE users (id integer PRIMARY KEY, displayName text)")
        pg.execute("INSERT INTO users VALUES (1, 'a'), (2, 'b')")
        pg.execute("""INSERT INTO "Badges" VALUES (1, 'gold'), (2, 'silver')""")
        pg.execute("INSERT INTO userBadges VALUES (1, 1), (1, 2), (2, 2)")
        sql = (
            'SELECT u.displayName, b."Name" FROM userBadges AS UB, "Badges" AS b, Users AS u '
            'WHERE ub.USERID = u.Id AND Ub."badgeId" = B.id ORDER BY 1, 2'
        )
        rw = plan_query(sql, dialect="postgres", connector=pg)
        assert rw.changed, rw.reason
        assert '"Badges"' in rw.sql and '"badgeId"' in rw.sql and '"Name"' in rw.sql
        expected = [("a", "gold"), ("a", "silver"), ("b", "silver")]
        assert pg.run_with_join_order(rw.sql).rows == pg.fetch(sql).rows == expected
