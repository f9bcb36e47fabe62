"""The embedded DuckDB backend: the proxy answers the PostgreSQL protocol itself, on one shared DuckDB database.

`session.DuckBackend` is the entry point (logins in `auth`, then a `protocol.DuckSession` per client); the rest
is what serving PostgreSQL clients from DuckDB takes: the emulated catalog and settings, types and values in
both formats, parameters, cursors, savepoints, COPY, the dialect translation and the error codes.
"""
