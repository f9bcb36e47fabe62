"""One SELECT block (sqlglot AST) → `QueryGraph`, or `Unsupported` with the reason.

Only inner joins are reordered: comma joins, `[INNER] JOIN ... ON` and
`CROSS JOIN`. A chain of joins that contains an outer (or semi/anti/ASOF/positional) join is
kept as one fixed vertex, from its first item through its last outer join, so
its semantics never change. Constructs whose meaning depends on the FROM order
(USING/NATURAL column merging, LATERAL references, a bare `SELECT *`) make the
whole block pass through.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

from sqlglot import exp

from optimizer.graph import ColumnRef, Edge, QueryGraph, Relation

ColumnsOf = Callable[[str], Sequence[str] | None]
"""Column names of a base table, or None when the table is unknown."""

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


def _check_join(join: exp.Join) -> None:
    if join.args.get("using"):
        raise Unsupported("JOIN ... USING merges columns by FROM order")
    if (join.args.get("method") or "").upper() == "NATURAL":
        raise Unsupported("NATURAL JOIN merges columns by FROM order")


def _table_relation(item: exp.Expr, columns_of: ColumnsOf) -> tuple[Relation, dict[str, set[str] | None]]:
    """A FROM item that is a single vertex, and the column names visible through its alias."""
    if isinstance(item, exp.Lateral) or (isinstance(item, exp.Subquery) and item.args.get("lateral")):
        raise Unsupported("LATERAL references earlier FROM items")
    if isinstance(item, exp.Table):
        if not isinstance(item.this, exp.Identifier):
            raise Unsupported(f"table function {item.sql()!r} in FROM")
        name = ".".join(p.name for p in item.parts)
        alias = item.alias_or_name
        cols = columns_of(name)
        if cols is None:
            raise Unsupported(f"unknown table {name!r} (a CTE or a table the engine does not have)")
        visible = {c.lower() for c in cols}
        alias_cols = item.args.get("alias") and item.args["alias"].columns
        if alias_cols:
            visible = {c.name.lower() for c in alias_cols}
        return Relation(alias, item, ((alias, name),), (), "table"), {alias: visible}
    if isinstance(item, exp.Subquery) and item.alias:
        query = item.this
        names = [c.name for c in item.args["alias"].columns] if item.args["alias"].columns else query.named_selects
        return Relation(item.alias, item, ((item.alias, None),), (), "derived"), {
            item.alias: {n.lower() for n in names}
        }
    raise Unsupported(f"FROM item {item.sql()!r} is not a table or an aliased subquery")


def _unit_relation(
    chain: list[tuple[exp.Expr, exp.Join | None]], columns_of: ColumnsOf
) -> tuple[Relation, dict[str, set[str] | None]]:
    """A chain prefix ending in an outer join, kept verbatim as one vertex."""
    tables: list[tuple[str, str | None]] = []
    visible: dict[str, set[str] | None] = {}
    for item, join in chain:
        if join is not None:
            _check_join(join)
        inner = _flatten_parenthesised(item) or [(item, None)]
        for sub, _ in inner:
            rel, cols = _table_relation(sub, columns_of)
            tables.extend(rel.tables)
            visible.update(cols)
    first = chain[0][0].copy()
    first.set("joins", [j.copy() for _, j in chain[1:] if j is not None])
    return Relation(tables[0][0], exp.Subquery(this=first), tuple(tables), (), "unit"), visible


def _has_subquery(node: exp.Expr) -> bool:
    return any(isinstance(n, exp.Select | exp.Subquery | exp.Exists) for n in node.walk())


def _resolve(
    column: exp.Column, visible: dict[str, set[str] | None], owner: dict[str, int]
) -> tuple[int, ColumnRef] | None:
    """The relation a column belongs to, or None for an outer (correlated) or unresolvable reference."""
    if column.table:
        alias = column.table
        return (owner[alias], ColumnRef(alias, column.name)) if alias in owner else None
    hits = [a for a, cols in visible.items() if cols is not None and column.name.lower() in cols]
    if len(hits) != 1:
        return None
    return owner[hits[0]], ColumnRef(hits[0], column.name)


def extract(select: exp.Select, columns_of: ColumnsOf) -> Block:
    """Build the join graph of `select` (its own block only; nested blocks are separate)."""
    items = _from_items(select)
    chains: list[list[tuple[exp.Expr, exp.Join | None]]] = []
    for item, join in items:
        if join is None or _is_comma(join):
            chains.append([])
        chains[-1].append((item, join))

    relations: list[Relation] = []
    visible: dict[str, set[str] | None] = {}
    on_conjuncts: list[exp.Expr] = []
    for chain in chains:
        outer = [k for k, (_, join) in enumerate(chain) if join is not None and not _is_inner(join)]
        start = 0
        if outer:
            rel, cols = _unit_relation(chain[: outer[-1] + 1], columns_of)
            relations.append(rel)
            visible.update(cols)
            start = outer[-1] + 1
        for item, join in chain[start:]:
            if join is not None:
                _check_join(join)
                on_conjuncts += conjuncts(join.args.get("on"))
            rel, cols = _table_relation(item, columns_of)
            if rel.alias in visible:
                raise Unsupported(f"alias {rel.alias!r} is used twice")
            relations.append(rel)
            visible.update(cols)

    if len(relations) > 1 and any(isinstance(p, exp.Star) for p in select.expressions):
        raise Unsupported("SELECT * takes its column order from the FROM order")
    owner = {alias: i for i, rel in enumerate(relations) for alias in rel.aliases}
    local: list[list[exp.Expr]] = [[] for _ in relations]
    edges: list[Edge] = []
    residual: list[exp.Expr] = []
    kept: list[exp.Expr] = []
    for pred in conjuncts(select.args["where"].this if select.args.get("where") else None) + on_conjuncts:
        refs = None if _has_subquery(pred) else _references(pred, visible, owner)
        if refs is None or len(refs) not in (1, 2):
            residual.append(pred)
            kept.append(pred)
        elif len(refs) == 1:
            local[next(iter(refs))].append(pred)
            kept.append(pred)
        else:
            edges.append(_edge(pred, sorted(refs), visible, owner))
    relations = [
        Relation(r.alias, r.source, r.tables, tuple(preds), r.kind) for r, preds in zip(relations, local, strict=True)
    ]
    return Block(select, QueryGraph(tuple(relations), tuple(edges), tuple(residual)), tuple(kept))


def _references(pred: exp.Expr, visible: dict[str, set[str] | None], owner: dict[str, int]) -> set[int] | None:
    refs: set[int] = set()
    for column in pred.find_all(exp.Column):
        hit = _resolve(column, visible, owner)
        if hit is None:
            return None
        refs.add(hit[0])
    return refs


def _edge(pred: exp.Expr, pair: list[int], visible: dict[str, set[str] | None], owner: dict[str, int]) -> Edge:
    left, right = pair
    node = pred.unnest() if isinstance(pred, exp.Paren) else pred
    ops = _COMPARISONS.get(type(node))
    if ops is None:
        return Edge(left, right, pred, "other", None)
    a, b = node.args.get("this"), node.args.get("expression")
    if isinstance(a, exp.Column) and isinstance(b, exp.Column):
        ra, rb = _resolve(a, visible, owner), _resolve(b, visible, owner)
        if ra is not None and rb is not None and ra[0] != rb[0]:
            if ra[0] == left:
                return Edge(left, right, pred, ops[0], (ra[1], rb[1]))
            return Edge(left, right, pred, ops[1], (rb[1], ra[1]))
    return Edge(left, right, pred, ops[0], None)
