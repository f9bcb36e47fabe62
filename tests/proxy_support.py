"""A relay session without sockets, for tests that feed the Python relay's callbacks directly."""

from __future__ import annotations

from server.proxy.cancel import CancelRegistry
from server.proxy.conn import Conn
from server.proxy.metrics import ProxyMetrics
from server.proxy.pg_session import PostgresSession


class _Sink:
    def write(self, data: bytes) -> None:
        pass

    def is_closing(self) -> bool:
        return False


def socketless_session() -> PostgresSession:
    """A relay session with no sockets: tests feed its callbacks and look at its state."""
    session = PostgresSession(
        Conn(),
        b"",
        {},
        upstream=("127.0.0.1", 1),
        metrics=ProxyMetrics(),
        registry=CancelRegistry(),
        interceptor=None,
        max_message_bytes=1 << 20,
        message_timeout_s=5,
        connect_timeout_s=5,
    )
    session._client.transport = _Sink()  # type: ignore[assignment]
    return session
