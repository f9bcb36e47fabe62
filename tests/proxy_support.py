"""What the relay tests share: a session without sockets, and a server reply with every kind of note in it."""

from __future__ import annotations

from rlqopt.server.proxy import wire
from rlqopt.server.proxy.cancel import CancelRegistry
from rlqopt.server.proxy.conn import Conn
from rlqopt.server.proxy.metrics import ProxyMetrics
from rlqopt.server.proxy.postgres.session import PostgresSession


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


# Each message the fast-mode scan notes (ReadyForQuery in two states, an error, a DEALLOCATE ALL tag) and a
# DataRow long enough to be cut inside its body: tests split it at every point.
NOTED_REPLY = (
    wire.row_description([wire.Column("a", 23)])
    + wire.data_row([b"x" * 300])
    + wire.command_complete("SELECT 1")
    + wire.error_response("boom")
    + wire.ready_for_query("E")
    + wire.command_complete("DEALLOCATE ALL")
    + wire.ready_for_query("I")
)
