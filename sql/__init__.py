"""rlqopt's SQL assets: the job tables' migrations, and the TPC-H and JOB schemas and queries.

The folder stays at the top of the checkout, where the design puts it, and is an importable package only
so that its files ship inside the wheel as package data (pyproject's ``package-data``) and are read with
`importlib.resources` from wherever the code is installed, never from a path relative to the checkout.
"""

from __future__ import annotations

from importlib.resources import files
from importlib.resources.abc import Traversable


def asset(*parts: str) -> Traversable:
    """The file or folder ``sql/<parts...>``, e.g. ``asset("tpch", "queries")``."""
    return files(__name__).joinpath(*parts)
