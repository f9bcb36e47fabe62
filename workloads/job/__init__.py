"""The Join Order Benchmark: query files, schema and standard splits, and a loader for the real IMDB CSVs."""

from workloads.job import splits
from workloads.job.queries import load_queries, sort_key

__all__ = ["load_queries", "sort_key", "splits"]
