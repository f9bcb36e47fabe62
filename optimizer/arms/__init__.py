"""Physical choices on top of the join order: the arms the serving guard chooses among, and a model of their latency.

An arm is a join order (the engine's own, or the learned planner's forced) under a hint set (per-statement
planner settings, as Bao uses them: PostgreSQL has no per-join hints without an extension, but
``enable_nestloop = off`` and friends, set for one statement, steer every join of it). `hints` names the
arms, `features` describes an arm's plan from the engine's EXPLAIN and the optimizer's (corrected)
cardinalities, and `model` regresses an arm's latency relative to the native plan from those features.
"""
