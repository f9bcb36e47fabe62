"""The arm model's predictions for the arms of one statement.

A prediction needs each arm's plan, which costs one EXPLAIN per arm on PostgreSQL (planning only,
nothing runs), re-costed with the optimizer's cardinalities (`features`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from rlqopt.connectors import Connector
from rlqopt.optimizer.arms.features import PlanCost, arm_features, recost
from rlqopt.optimizer.arms.hints import Proposal
from rlqopt.optimizer.arms.model import ArmModel
from rlqopt.optimizer.context import PlanningContext
from rlqopt.optimizer.engine_plans import postgres_plan


def plan_costs(connector: Connector, offered: Sequence[Proposal], ctx: PlanningContext) -> list[PlanCost]:
    """Each arm's engine plan (EXPLAIN under its settings) re-costed with `ctx`'s cardinalities (PostgreSQL)."""
    from rlqopt.connectors.postgres import PostgresConnector

    if not isinstance(connector, PostgresConnector):
        raise ValueError("arm plans need PostgreSQL's planner settings")
    return [
        recost(postgres_plan(ctx.graph, connector.explain(p.sql, settings=dict(p.settings)).raw[0]["Plan"]), ctx)
        for p in offered
    ]


def with_predictions(
    connector: Connector, offered: Sequence[Proposal], ctx: PlanningContext, model: ArmModel
) -> list[Proposal]:
    """`offered` (native first) with the model's predictions filled in; native's is 0 by definition."""
    costs = plan_costs(connector, offered, ctx)
    rows = np.stack([arm_features(p.arm, c, costs[0], ctx.graph.n) for p, c in zip(offered, costs, strict=True)])
    guesses, uncertain = model.estimate(rows)
    return [
        replace(p, predicted=0.0, uncertainty=0.0) if p.arm.is_native
        else replace(p, predicted=float(g), uncertainty=float(u))
        for p, g, u in zip(offered, guesses, uncertain, strict=True)
    ]  # fmt: skip
