"""What an imported query is to the optimizer: reorderable, or left as written and why.

Import keeps every statement (the user's workload is theirs), but tells the user up front which queries
training will learn from, with the optimizer's own reason for the others, so a mistyped table name or an
unsupported construct shows at import, not as a silent gap in a model.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass

from rlqopt.connectors import Connector
from rlqopt.optimizer.api import plan_query
from rlqopt.server.workloads.importing import ImportedQuery


@dataclass(frozen=True)
class ImportCheck:
    reorderable: int
    reasons: dict[str, int]  # why the other queries are left as written, with how many

    @property
    def summary(self) -> str:
        parts = [f"{self.reorderable} reorderable"] + [f"{n} {why}" for why, n in self.reasons.items()]
        return ", ".join(parts)


def check_queries(queries: Sequence[ImportedQuery], connector: Connector) -> ImportCheck:
    """Plan each query with DPccp on the connected database; count the rewrites and the reasons for the rest."""
    reasons: Counter[str] = Counter()
    ok = 0
    for query in queries:
        result = plan_query(query.sql, dialect=connector.dialect, connector=connector)
        if result.changed:
            ok += 1
        else:
            reasons[(result.reason or "unchanged").split(":")[0]] += 1
    return ImportCheck(ok, dict(reasons.most_common()))
