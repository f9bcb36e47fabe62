"""Bind parameters on the embedded backend: their types, as DuckDB's binder resolves them, and their values.

A client that leaves a parameter's type open (OID 0 in Parse: asyncpg, node-postgres,
pgjdbc's `setDate`) learns it from ParameterDescription and sends the value in that type,
in binary or text. DuckDB's Python API does not report a prepared statement's parameter
types, but its plan does: `json_serialize_plan` binds the statement without running it and
writes each `$n` with the type the binder gave it (`a = $1` takes `a`'s type, `$1::int`
the cast's). A parameter DuckDB cannot type (`SELECT $1`) is `text`, as PostgreSQL
resolves it.
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable, Sequence
from typing import Any

from rlqopt.server.proxy.duckdb import binary as duck_binary
from rlqopt.server.proxy.duckdb import values as duck_values
from rlqopt.server.proxy.duckdb.types import TEXT, pg_type

PARAM = re.compile(r"\$(\d+)")
# A text parameter of unknown type is passed to DuckDB as a string, which DuckDB casts to the type the statement
# gives it, as PostgreSQL reads it, except for these shapes (a date with a time or zone after it, an array
# literal, hex bytea, on/off): only for them is the type looked up, so other statements pay no extra plan.
_READ_DIFFERENTLY = re.compile(r"\s*(?:\{|\\x|\d{4,}-\d{1,2}-\d{1,2}\s*\S|o(?:n|ff?)\s*$)", re.I)
_MAX_ONE_BY_ONE = 16  # parameters typed one at a time when some cannot be typed at all


def count(sql: str) -> int:
    """How many parameters a statement has: its highest `$n`."""
    return max((int(n) for n in PARAM.findall(sql)), default=0)


def _type_name(found: dict[str, Any]) -> str:
    """DuckDB's name for a type as its plan serialises it (`DECIMAL(15,2)`, `INTEGER[]` ...)."""
    name, info = str(found.get("id", "")), found.get("type_info") or {}
    if name == "DECIMAL":
        return f"DECIMAL({info.get('width')},{info.get('scale')})"
    if name in ("LIST", "ARRAY"):
        return _type_name(info.get("child_type") or {}) + "[]"
    if info.get("alias") == "JSON":
        return "JSON"
    return name


def plan_types(plan: str) -> dict[int, str]:
    """Each parameter's DuckDB type in a `json_serialize_plan` result; empty when DuckDB could not plan it."""
    tree = json.loads(plan)
    found: dict[int, str] = {}
    if not isinstance(tree, dict) or tree.get("error"):
        return found
    stack: list[Any] = [tree]
    while stack:
        node = stack.pop()
        if isinstance(node, dict):
            if node.get("expression_class") == "BOUND_PARAMETER" and str(node.get("identifier", "")).isdigit():
                found[int(node["identifier"])] = _type_name(node.get("return_type") or {})
            stack.extend(node.values())
        elif isinstance(node, list):
            stack.extend(node)
    return found


def _alone(sql: str, k: int) -> str:
    """`sql` with every parameter but `$k` replaced by NULL."""

    def other(found: re.Match[str]) -> str:
        return found.group(0) if int(found.group(1)) == k else "NULL"

    return PARAM.sub(other, sql)


def infer(sql: str, n: int, serialize: Callable[[str], str]) -> tuple[int, ...]:
    """The OIDs of `sql`'s `n` parameters, from DuckDB's plans (`serialize` runs `json_serialize_plan`).

    DuckDB plans nothing when one parameter cannot be typed, so then each is typed alone,
    the others replaced by NULL, up to `_MAX_ONE_BY_ONE` parameters.
    """
    found = plan_types(serialize(sql)) if n else {}
    if n and len(found) < n and n <= _MAX_ONE_BY_ONE:
        for k in range(1, n + 1):
            if k not in found:
                found[k] = plan_types(serialize(_alone(sql, k))).get(k, "VARCHAR")
    return tuple(pg_type(found[k]).oid if k in found else TEXT for k in range(1, n + 1))


def needs_types(declared: Sequence[int], params: Sequence[bytes | None], binary: Sequence[bool]) -> bool:
    """Whether a Bind's values can only be read with the types DuckDB gives the parameters (see `_READ_DIFFERENTLY`)."""
    for i, raw in enumerate(params):
        if raw is None or (i < len(declared) and declared[i]):
            continue
        if binary[i] or _READ_DIFFERENTLY.match(raw.decode(errors="replace")):
            return True
    return False


def from_param(raw: bytes | None, oid: int, binary: bool) -> Any:
    """A bound parameter as the Python value DuckDB is given (None is NULL)."""
    if raw is None:
        return None
    return duck_binary.decode(raw, oid) if binary else duck_values.from_text(raw.decode(), oid)
