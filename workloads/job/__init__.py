"""The Join Order Benchmark: query files, schema and standard splits, and a loader for the real IMDB CSVs."""

from rlqopt.workloads.job import splits
from rlqopt.workloads.job.queries import load_queries, sort_key

__all__ = ["load_queries", "sort_key", "splits"]
