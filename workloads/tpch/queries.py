"""The 22 TPC-H query templates and their rendering to SQL.

The template text lives in ``sql/tpch/queries/NN.sql`` with ``${SLOT}`` markers. Both engines accept the
same standard SQL for all 22 queries (tests run every one on each), so `render` takes a dialect to
check it and to keep callers honest, not to rewrite the text. Slot values are rendered with
`connectors.quote_literal`, never spliced in as raw strings.
"""

from __future__ import annotations

import string
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from functools import cache
from typing import Any, get_args

import numpy as np

from rlqopt.connectors.base import Dialect
from rlqopt.connectors.quoting import quote_literal
from rlqopt.sql import asset
from rlqopt.workloads.tpch import params as tpch_params

QUERY_DIR = asset("tpch", "queries")
TEMPLATE_IDS = tuple(range(1, 23))

# Slots that are not a parameter as is: LIKE patterns built from one or two parameters, and Q1's
# interval literal, which the specification writes as the string '[DELTA]'.
_DERIVED: dict[int, Callable[[tpch_params.Params], dict[str, Any]]] = {
    1: lambda p: {"DELTA": str(p["DELTA"])},
    2: lambda p: {"TYPE_PATTERN": f"%{p['TYPE']}"},
    9: lambda p: {"COLOR_PATTERN": f"%{p['COLOR']}%"},
    13: lambda p: {"COMMENT_PATTERN": f"%{p['WORD1']}%{p['WORD2']}%"},
    16: lambda p: {"TYPE_PATTERN": f"{p['TYPE']}%"},
    20: lambda p: {"COLOR_PATTERN": f"{p['COLOR']}%"},
}


@dataclass(frozen=True)
class TpchQuery:
    template: int
    params: tpch_params.Params
    sql: str


@cache
def templates() -> dict[int, str]:
    """Template number -> template text with ``${SLOT}`` markers."""
    return {n: (QUERY_DIR / f"{n:02d}.sql").read_text() for n in TEMPLATE_IDS}


def render(template: int, params: tpch_params.Params, dialect: Dialect = "postgres") -> str:
    """SQL for `template` with `params` bound as literals."""
    if dialect not in get_args(Dialect):
        raise ValueError(f"unknown dialect {dialect!r}; expected one of {get_args(Dialect)}")
    if template not in TEMPLATE_IDS:
        raise tpch_params.ParameterError(f"TPC-H has templates 1..22, not {template!r}")
    slots = {**params, **_DERIVED.get(template, lambda _: {})(params)}
    text = string.Template(templates()[template])
    needed = {m.group("named") or m.group("braced") for m in text.pattern.finditer(text.template)} - {None}
    missing = sorted(needed - set(slots))
    if missing:
        raise tpch_params.ParameterError(f"TPC-H Q{template} needs parameter(s) {', '.join(missing)}")
    return text.substitute({name: quote_literal(slots[name]) for name in needed}).strip()


def validation_queries(dialect: Dialect = "postgres", sf: float = 1.0) -> dict[int, str]:
    """All 22 queries with the specification's validation parameters."""
    return {n: render(n, tpch_params.validation(n, sf), dialect) for n in TEMPLATE_IDS}


def generate_queries(
    count: int,
    seed: int,
    *,
    sf: float = 1.0,
    dialect: Dialect = "postgres",
    templates_used: tuple[int, ...] = TEMPLATE_IDS,
) -> Iterator[TpchQuery]:
    """`count` queries cycling through `templates_used`, each with fresh parameters from one seeded stream."""
    if count < 0:
        raise ValueError(f"query count must be >= 0, got {count}")
    unknown = sorted(set(templates_used) - set(TEMPLATE_IDS))
    if unknown:
        raise tpch_params.ParameterError(f"unknown TPC-H template(s) {unknown}; expected 1..22")
    rng = np.random.default_rng(seed)
    for i in range(count):
        template = templates_used[i % len(templates_used)]
        p = tpch_params.generate(template, rng, sf)
        yield TpchQuery(template, p, render(template, p, dialect))
