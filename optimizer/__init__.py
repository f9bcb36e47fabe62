"""Join-order optimisation: SQL → query graph → plan (classical enumerators, cost models) → rewritten SQL.

The entry point is `optimizer.api.plan_query`; docs/optimizer.md describes the pieces and
docs/cost-models.md the cost formulas.
"""
