"""Surgical cloth tensioning (thesis ch. 6): sheet, contours, cut geometry, env, analytic prior, policies.

Modules, bottom up: `sheet` (physics), `contours`, `geometry` (strokes, regions, the error), `env`
(the Gymnasium environment), `analytic` (linearised equilibrium + convex program), `policies`
(baselines, one episode), `learning` (DQN on `rl/`), `methods` (the six methods by name).
"""
