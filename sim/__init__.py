"""Companion simulations on the shared DQN core in `rl/` (DESIGN.md §1.3).

`sim.cloth`: surgical cloth tensioning (thesis ch. 6), a mass-spring sheet cut along a contour while
tensioning arms move pinch points, with its analytic prior, baselines and DQN policies (docs/sim.md).
The robot options work (DDO, TSC + SWIRL) has no issue yet, so nothing else lives here.
"""
