"""The fingerprint of a database's schema: a workload records the one it was taken on, and latency training
checks that every replica it sends plans to holds the same tables as the database it trains on."""

from __future__ import annotations

import hashlib
import json

from rlqopt.connectors.base import Connector


def schema_fingerprint(connector: Connector) -> str:
    """A hash of every table's columns and types, as the engine stores them: the same schema gives the same hash."""
    layout = {table: connector.columns(table) for table in sorted(connector.tables())}
    return hashlib.sha256(json.dumps(layout, sort_keys=True).encode()).hexdigest()[:16]
