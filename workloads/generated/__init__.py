"""Random user databases on demand: a seeded schema with mixed-case names, skewed and correlated data, and a
join-query workload drawn from that data (docs/workloads.md). Harness code: core packages never import it."""

from rlqopt.workloads.generated.data import GENERATOR_VERSION
from rlqopt.workloads.generated.queries import GeneratedQuery, generate_queries
from rlqopt.workloads.generated.schema import Schema, random_schema
from rlqopt.workloads.generated.workload import BENCH_SCALE, GeneratedWorkload, generate_database

__all__ = [
    "BENCH_SCALE",
    "GENERATOR_VERSION",
    "GeneratedQuery",
    "GeneratedWorkload",
    "Schema",
    "generate_database",
    "generate_queries",
    "random_schema",
]
