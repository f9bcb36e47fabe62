"""The front doors: the `rlqopt` CLI, the PG-wire proxy, the HTTP API and the job worker."""
