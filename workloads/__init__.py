"""Workloads for the harness: TPC-H, JOB, and a synthetic IMDB for JOB. Never imported by the engine-side packages."""
