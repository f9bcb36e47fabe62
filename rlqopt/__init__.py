"""rlqopt: the one namespace its packages install under.

In a checkout each package here is a symlink to the top-level folder of the same name
(`rlqopt/server -> ../server`); the wheel holds the files themselves (docs/architecture.md, Packaging).
"""
