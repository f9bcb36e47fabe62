"""The PostgreSQL backend: one upstream connection per client, relayed, with decided statements rewritten.

`session.PostgresSession` is the session loop; `reply_scan` (fast mode), `tracking` (tracking mode's queue)
and `intercept` (rewriting decided statements) share the state in `state`.
"""
