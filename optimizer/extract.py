"""One SELECT block (sqlglot AST) → `QueryGraph`, or `Unsupported` with the reason.

Only inner joins are reordered: comma joins, `[INNER] JOIN ... ON` and
`CROSS JOIN`. A chain of joins that contains an outer (or semi/anti/ASOF/positional) join is
kept as one fixed vertex, from its first item through its last outer join, so
its semantics never change. Constructs whose meaning depends on the FROM order
(USING/NATURAL column merging, LATERAL references, a bare `SELECT *`) make the
whole block pass through.

Names bind as the engine binds them (`connectors.identifiers`): a table, an alias
or a column written unquoted folds to lower case, and the engine's dialect decides
how the result is compared with stored names. The graph carries the stored names of
tables and columns, so the catalog answers for exactly the objects the engine reads;
relations keep their aliases as written.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from sqlglot import exp

from rlqopt.connectors.base import Dialect
from rlqopt.connectors.identifiers import Names, fold, name_key
from rlqopt.optimizer.catalog import ColumnsOf, TableColumns
from rlqopt.optimizer.graph import ColumnRef, Edge, QueryGraph, Relation

_COMPARISONS: dict[type[exp.Expr], tuple[str, str]] = {
    # operator, and the operator with its sides swapped
    exp.EQ: ("=", "="),
    exp.NEQ: ("!=", "!="),
    exp.LT: ("<", ">"),
    exp.GT: (">", "<"),
    exp.LTE: ("<=", ">="),
    exp.GTE: (">=", "<="),
}


class Unsupported(Exception):
    """The block cannot be reordered safely; the message says why."""


@dataclass(frozen=True)
class Block:
    """A SELECT block's join graph plus the conjuncts that stay in its WHERE, in their original order."""

    select: exp.Select
    graph: QueryGraph
    where: tuple[exp.Expr, ...]


def conjuncts(node: exp.Expr | None) -> list[exp.Expr]:
    """Split a predicate on AND, looking through parentheses."""
    if node is None:
        return []
    if isinstance(node, exp.Paren) and isinstance(node.this, exp.And):
        return conjuncts(node.this)
    if isinstance(node, exp.And):
        return conjuncts(node.left) + conjuncts(node.right)
    return [node]


def _is_inner(join: exp.Join) -> bool:
    kind = (join.args.get("kind") or "").upper()
    return not join.args.get("side") and not join.args.get("method") and kind in ("", "INNER", "CROSS")


def _is_comma(join: exp.Join) -> bool:
    return not any(join.args.get(k) for k in ("kind", "side", "method", "on", "using"))


def _flatten_parenthesised(item: exp.Expr) -> list[tuple[exp.Expr, exp.Join | None]] | None:
    """`(a JOIN b ON ...)` without an alias: its items, when every join inside is inner."""
    if not (isinstance(item, exp.Subquery) and not item.alias and isinstance(item.this, exp.Table)):
        return None
    joins = item.this.args.get("joins") or []
    if not joins or not all(_is_inner(j) for j in joins):
        return None
    first = item.this.copy()
    first.set("joins", None)
    return [(first, None), *((j.this, j) for j in joins)]


def _from_items(select: exp.Select) -> list[tuple[exp.Expr, exp.Join | None]]:
    from_ = select.args.get("from_")
    if from_ is None:
        raise Unsupported("no FROM clause")
    items: list[tuple[exp.Expr, exp.Join | None]] = [(from_.this, None)]
    items += [(j.this, j) for j in select.args.get("joins") or []]
    out: list[tuple[exp.Expr, exp.Join | None]] = []
    for item, join in items:
        inner = _flatten_parenthesised(item)
        if inner is None:
            out.append((item, join))
            continue
        if join is not None and not _is_inner(join):
            out.append((item, join))  # an outer join of a parenthesised block: kept whole below
            continue
        out.append((inner[0][0], join))
        out.extend(inner[1:])
    return out


def _quoted(node: exp.Expr) -> bool:
    return isinstance(node, exp.Identifier) and bool(node.quoted)


def _folded(node: exp.Expr) -> str:
    return fold(node.name, quoted=_quoted(node))


@dataclass(frozen=True)
class _Binder:
    """How the engine binds this block's names: its dialect, and the catalog's stored names for tables."""

    columns_of: ColumnsOf
    dialect: Dialect

    @classmethod
    def of(cls, columns_of: ColumnsOf) -> _Binder:
        return cls(columns_of, columns_of.dialect if isinstance(columns_of, TableColumns) else "postgres")

    def key(self, node: exp.Expr) -> str:
        """What the engine compares when it looks `node` (an identifier) up."""
        return name_key(self.dialect, _folded(node))

    def names(self, stored: list[str]) -> Names:
        return Names(self.dialect, stored)

    def table(self, item: exp.Table) -> tuple[str, list[str]] | None:
        """The stored name and columns of the table `item` names, or None when the engine has no such table."""
        name = ".".join(_folded(part) for part in item.parts)
        cols = self.columns_of(name)
        if cols is None:
            return None
        stored = self.columns_of.stored(name) if isinstance(self.columns_of, TableColumns) else None
        return stored or name, list(cols)


@dataclass(frozen=True)
class _Visible:
    """An alias of the block: what the engine compares, how the query spelled it, its columns (None: unknown)."""

    key: str
    alias: str
    columns: Names | None


def _output_names(query: exp.Expr) -> list[exp.Expr] | None:
    """The identifiers naming a subquery's output columns, or None when a `*` hides some of them."""
    out: list[exp.Expr] = []
    for e in query.selects if isinstance(query, exp.Query) else ():
        if isinstance(e, exp.Star) or (isinstance(e, exp.Column) and isinstance(e.this, exp.Star)):
            return None
        if isinstance(e, exp.Alias):
            out.append(e.args["alias"])
        elif isinstance(e, exp.Column):
            out.append(e.this)
    return out  # an unnamed expression's engine-made name (`count`, `?column?`) is left unresolvable


def _check_join(join: exp.Join) -> None:
    if join.args.get("using"):
        raise Unsupported("JOIN ... USING merges columns by FROM order")
    if (join.args.get("method") or "").upper() == "NATURAL":
        raise Unsupported("NATURAL JOIN merges columns by FROM order")


def _table_relation(item: exp.Expr, binder: _Binder) -> tuple[Relation, list[_Visible]]:
    """A FROM item that is a single vertex, and the alias (with its columns) it makes visible."""
    if isinstance(item, exp.Lateral) or (isinstance(item, exp.Subquery) and item.args.get("lateral")):
        raise Unsupported("LATERAL references earlier FROM items")
    alias_node = item.args.get("alias")
    if isinstance(item, exp.Table):
        if not isinstance(item.this, exp.Identifier):
            raise Unsupported(f"table function {item.sql()!r} in FROM")
        found = binder.table(item)
        if found is None:
            name = ".".join(p.name for p in item.parts)
            raise Unsupported(f"unknown table {name!r} (a CTE or a table the engine does not have)")
        stored, cols = found
        alias = item.alias_or_name
        spelled = alias_node.this if alias_node is not None and alias_node.this is not None else item.this
        if alias_node is not None and alias_node.columns:
            cols = [_folded(c) for c in alias_node.columns]
        visible = _Visible(binder.key(spelled), alias, binder.names(cols))
        return Relation(alias, item, ((alias, stored),), (), "table"), [visible]
    if isinstance(item, exp.Subquery) and isinstance(alias_node, exp.TableAlias) and item.alias:
        idents = list(alias_node.columns) or _output_names(item.this)
        names = None if idents is None else binder.names([_folded(i) for i in idents])
        visible = _Visible(binder.key(alias_node.this), item.alias, names)
        return Relation(item.alias, item, ((item.alias, None),), (), "derived"), [visible]
    raise Unsupported(f"FROM item {item.sql()!r} is not a table or an aliased subquery")


def _unit_relation(chain: list[tuple[exp.Expr, exp.Join | None]], binder: _Binder) -> tuple[Relation, list[_Visible]]:
    """A chain prefix ending in an outer join, kept verbatim as one vertex."""
    tables: list[tuple[str, str | None]] = []
    visible: list[_Visible] = []
    for item, join in chain:
        if join is not None:
            _check_join(join)
        inner = _flatten_parenthesised(item) or [(item, None)]
        for sub, _ in inner:
            rel, seen = _table_relation(sub, binder)
            tables.extend(rel.tables)
            visible.extend(seen)
    first = chain[0][0].copy()
    first.set("joins", [j.copy() for _, j in chain[1:] if j is not None])
    return Relation(tables[0][0], exp.Subquery(this=first), tuple(tables), (), "unit"), visible


@dataclass
class _Scope:
    """The block's aliases by what the engine compares, and the relation each belongs to."""

    binder: _Binder
    visible: dict[str, _Visible] = field(default_factory=dict)
    owner: dict[str, int] = field(default_factory=dict)
    spelled: set[str] = field(default_factory=set)

    def add(self, index: int, seen: list[_Visible]) -> None:
        for v in seen:
            # The spelling too: the graph finds relations by alias as written.
            if v.key in self.visible or v.alias in self.spelled:
                raise Unsupported(f"alias {v.alias!r} is used twice")
            self.visible[v.key] = v
            self.owner[v.key] = index
            self.spelled.add(v.alias)


def _has_subquery(node: exp.Expr) -> bool:
    return any(isinstance(n, exp.Select | exp.Subquery | exp.Exists) for n in node.walk())


def _resolve(column: exp.Column, scope: _Scope) -> tuple[int, ColumnRef] | None:
    """The relation a column belongs to, or None for an outer (correlated) or unresolvable reference."""
    table = column.args.get("table")
    if table is not None:
        v = scope.visible.get(scope.binder.key(table))
        if v is None:
            return None
        stored = v.columns.find(column.name, quoted=_quoted(column.this)) if v.columns is not None else None
        return scope.owner[v.key], ColumnRef(v.alias, stored or _folded(column.this))
    if any(v.columns is None for v in scope.visible.values()):
        return None  # a relation with unknown columns might hold it
    hits = [
        (v, stored)
        for v in scope.visible.values()
        if v.columns is not None and (stored := v.columns.find(column.name, quoted=_quoted(column.this)))
    ]
    if len(hits) != 1:
        return None
    v, stored = hits[0]
    return scope.owner[v.key], ColumnRef(v.alias, stored)


def extract(select: exp.Select, columns_of: ColumnsOf) -> Block:
    """Build the join graph of `select` (its own block only; nested blocks are separate)."""
    items = _from_items(select)
    chains: list[list[tuple[exp.Expr, exp.Join | None]]] = []
    for item, join in items:
        if join is None or _is_comma(join):
            chains.append([])
        chains[-1].append((item, join))

    binder = _Binder.of(columns_of)
    scope = _Scope(binder)
    relations: list[Relation] = []
    on_conjuncts: list[exp.Expr] = []
    for chain in chains:
        outer = [k for k, (_, join) in enumerate(chain) if join is not None and not _is_inner(join)]
        start = 0
        if outer:
            rel, seen = _unit_relation(chain[: outer[-1] + 1], binder)
            scope.add(len(relations), seen)
            relations.append(rel)
            start = outer[-1] + 1
        for item, join in chain[start:]:
            if join is not None:
                _check_join(join)
                on_conjuncts += conjuncts(join.args.get("on"))
            rel, seen = _table_relation(item, binder)
            scope.add(len(relations), seen)
            relations.append(rel)

    if len(relations) > 1 and any(isinstance(p, exp.Star) for p in select.expressions):
        raise Unsupported("SELECT * takes its column order from the FROM order")
    local: list[list[exp.Expr]] = [[] for _ in relations]
    edges: list[Edge] = []
    residual: list[exp.Expr] = []
    kept: list[exp.Expr] = []
    for pred in conjuncts(select.args["where"].this if select.args.get("where") else None) + on_conjuncts:
        refs = None if _has_subquery(pred) else _references(pred, scope)
        if refs is None or len(refs) not in (1, 2):
            residual.append(pred)
            kept.append(pred)
        elif len(refs) == 1:
            local[next(iter(refs))].append(pred)
            kept.append(pred)
        else:
            edges.append(_edge(pred, sorted(refs), scope))
    relations = [
        Relation(r.alias, r.source, r.tables, tuple(preds), r.kind) for r, preds in zip(relations, local, strict=True)
    ]
    return Block(select, QueryGraph(tuple(relations), tuple(edges), tuple(residual)), tuple(kept))


def _references(pred: exp.Expr, scope: _Scope) -> set[int] | None:
    refs: set[int] = set()
    for column in pred.find_all(exp.Column):
        hit = _resolve(column, scope)
        if hit is None:
            return None
        refs.add(hit[0])
    return refs


def _edge(pred: exp.Expr, pair: list[int], scope: _Scope) -> Edge:
    left, right = pair
    node = pred.unnest() if isinstance(pred, exp.Paren) else pred
    ops = _COMPARISONS.get(type(node))
    if ops is None:
        return Edge(left, right, pred, "other", None)
    a, b = node.args.get("this"), node.args.get("expression")
    if isinstance(a, exp.Column) and isinstance(b, exp.Column):
        ra, rb = _resolve(a, scope), _resolve(b, scope)
        if ra is not None and rb is not None and ra[0] != rb[0]:
            if ra[0] == left:
                return Edge(left, right, pred, ops[0], (ra[1], rb[1]))
            return Edge(left, right, pred, ops[1], (rb[1], ra[1]))
    return Edge(left, right, pred, ops[0], None)
