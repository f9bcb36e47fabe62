"""Harvest the string filters of the JOB queries, so the synthetic IMDB can be made to contain them.

Each single-column filter on a string literal (``=``, ``IN``, ``LIKE``, and their negations) becomes
one `Filter`. When the filtered column belongs to a fact table whose type comes from a lookup table
(``movie_info.info`` with ``info_type.info = 'genres'``), the lookup literal is kept as the filter's
`context`, so the generator knows that 'Horror' is a genre and 'Sweden' a country.

The result is committed as ``job_filters.json`` (`rlqopt workload job-filters` rewrites it) so that
generating data never depends on the query files being present; a test keeps the two in sync.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from importlib.resources import files
from importlib.resources.abc import Traversable
from pathlib import Path

import sqlglot
from sqlglot import exp

# Read as package data, wherever the package is installed; `write_filters` rewrites the checkout's copy.
FILTERS_FILE = files("rlqopt.workloads.imdb") / "job_filters.json"
_CHECKOUT_FILE = Path(__file__).with_name("job_filters.json")

# Fact table -> (its type column, the lookup table, the lookup's label column).
TYPED_BY = {
    "movie_info": ("info_type_id", "info_type", "info"),
    "movie_info_idx": ("info_type_id", "info_type", "info"),
    "person_info": ("info_type_id", "info_type", "info"),
    "movie_companies": ("company_type_id", "company_type", "kind"),
    "cast_info": ("role_id", "role_type", "role"),
}


@dataclass(frozen=True)
class Filter:
    query: str
    table: str
    column: str
    op: str
    values: list[str]
    context: list[str] | None = None


def _ops(node: exp.Expr) -> tuple[str, exp.Column, list[str]] | None:
    """(operator, column, string literals) for a filter of one column against string literals."""
    negated = isinstance(node, exp.Not)
    inner = node.this if negated else node
    kinds: dict[type[exp.Expr], str] = {exp.EQ: "=", exp.NEQ: "<>", exp.Like: "like", exp.In: "in"}
    op = kinds.get(type(inner))
    if op is None or not isinstance(inner.this, exp.Column):
        return None
    values = inner.expressions if isinstance(inner, exp.In) else [inner.expression]
    if not values or not all(isinstance(v, exp.Literal) and v.is_string for v in values):
        return None
    negated = negated or bool(inner.args.get("negate"))
    return ("not " + op if negated else op), inner.this, [v.this for v in values]


def _disjuncts(node: exp.Expr) -> list[exp.Expr]:
    inner = node.unnest()
    return list(inner.flatten()) if isinstance(inner, exp.Or) else [inner]


def harvest_query(name: str, sql_text: str) -> list[Filter]:
    tree = sqlglot.parse_one(sql_text, read="postgres")
    tables = {t.alias_or_name: t.name for t in tree.find_all(exp.Table)}
    where = tree.find(exp.Where)
    if where is None:
        return []
    conjuncts = list(where.this.flatten()) if isinstance(where.this, exp.And) else [where.this]
    # alias of a fact table -> alias of the lookup table joined to its type column
    typed: dict[str, str] = {}
    for c in conjuncts:
        if isinstance(c, exp.EQ) and isinstance(c.this, exp.Column) and isinstance(c.expression, exp.Column):
            for fact, dim in ((c.this, c.expression), (c.expression, c.this)):
                spec = TYPED_BY.get(tables.get(fact.table, ""))
                if spec and fact.name == spec[0] and tables.get(dim.table) == spec[1]:
                    typed[fact.table] = dim.table
    raw: list[tuple[str, str, str, str, list[str]]] = []  # alias, table, column, op, values
    for c in conjuncts:
        for part in _disjuncts(c):
            found = _ops(part)
            if found is not None:
                op, col, values = found
                raw.append((col.table, tables[col.table], col.name, op, values))
    labels: dict[str, list[str]] = {}
    lookups = {(spec[1], spec[2]) for spec in TYPED_BY.values()}
    for alias, table, column, op, values in raw:
        if op in ("=", "in") and (table, column) in lookups:
            labels.setdefault(alias, []).extend(values)
    return [
        Filter(name, table, column, op, values, labels.get(typed.get(alias, "")) if alias in typed else None)
        for alias, table, column, op, values in raw
    ]


def harvest(queries: dict[str, str]) -> list[Filter]:
    return [f for name, sql_text in queries.items() for f in harvest_query(name, sql_text)]


def load_filters(path: Traversable = FILTERS_FILE) -> list[Filter]:
    return [Filter(**f) for f in json.loads(path.read_text())]


def write_filters(queries: dict[str, str], path: Path = _CHECKOUT_FILE) -> Path:
    """Harvest `queries` into `path`, by default the checkout's committed file."""
    path.write_text(json.dumps([asdict(f) for f in harvest(queries)], indent=None).replace("}, {", "},\n{") + "\n")
    return path
