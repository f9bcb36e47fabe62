"""TPC-H: data at any scale factor (tpchgen-cli), the 22 templates, and the specification's parameter rules."""

from rlqopt.workloads.tpch.data import generate, load_tpch, schema
from rlqopt.workloads.tpch.params import ParameterError, validation, violations
from rlqopt.workloads.tpch.queries import (
    TEMPLATE_IDS,
    TpchQuery,
    generate_queries,
    render,
    templates,
    validation_queries,
)

__all__ = [
    "TEMPLATE_IDS",
    "ParameterError",
    "TpchQuery",
    "generate",
    "generate_queries",
    "load_tpch",
    "render",
    "schema",
    "templates",
    "validation",
    "validation_queries",
    "violations",
]
