"""Companion simulations on the shared DQN core in `rl/` (DESIGN.md §1.3), as Gymnasium environments.

`sim.cloth`: surgical cloth tensioning (thesis ch. 6), a mass-spring sheet cut along a contour while
tensioning arms move pinch points, with its analytic prior, baselines and DQN policies (docs/sim.md).
`sim.options`: options from demonstrations (thesis ch. 2): Four Rooms, Deep Discovery of Options, DQN whose
actions are augmented by the options. `sim.swirl`: sub-task rewards from demonstrations (ch. 3): Transition
State Clustering, SWIRL, parallel parking and acrobot (docs/sim-options.md).
"""
