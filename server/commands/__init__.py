"""One module per `rlqopt` command group; `server.cli` wires them together."""
