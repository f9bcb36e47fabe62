"""Companion simulations on the shared DQN core in `rl/` (DESIGN.md §1.3).

This package will hold the cloth-tensioning environment (a mass-spring sheet cut along a contour while a
tensioning arm moves a pinch point, with its analytic prior and baselines) and the robot options work
(DDO options augmenting DQN, TSC + SWIRL), each as Gymnasium-style environments. No issue has asked for
them yet, so nothing lives here.
"""
