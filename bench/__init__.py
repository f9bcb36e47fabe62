"""Benchmark scripts: each prints a table and writes CSV/PNG/Markdown under docs/results/."""
