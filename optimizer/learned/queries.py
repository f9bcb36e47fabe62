"""Which join problem of a workload query DQ trains and is evaluated on."""

from __future__ import annotations

import sqlglot

from rlqopt.optimizer.extract import ColumnsOf
from rlqopt.optimizer.graph import QueryGraph
from rlqopt.optimizer.rewrite import find_blocks


def query_graph(sql: str, dialect: str, columns_of: ColumnsOf) -> QueryGraph:
    """The largest reorderable SELECT block of a workload query (JOB and TPC-H queries train on that one)."""
    found = find_blocks(sqlglot.parse_one(sql, read=dialect), columns_of)
    blocks = [f.block for f in found if f.block is not None]
    if not blocks:
        reasons = "; ".join(f.reason or "" for f in found)
        raise ValueError(f"no reorderable SELECT block: {reasons or 'no SELECT'}")
    return max(blocks, key=lambda b: b.graph.n).graph
