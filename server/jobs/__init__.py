"""Durable jobs: Postgres tables (sql/migrations), a store over them, and the worker that runs them.

State lives in the database rather than in the API process, so a restart of either the API or a
worker loses nothing, and several workers can share one queue (claims use ``FOR UPDATE SKIP LOCKED``).
"""
