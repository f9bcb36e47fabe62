"""A bare relay on uvloop: bench.proxy's reference for what the event loop and the interpreter cost.

Each chunk received from one side is written to the other by a one-line Python callback;
nothing is framed, inspected or counted. It is not a proxy anyone should deploy (it does
not speak the protocol at all, so it cannot intercept anything or close a session
cleanly); it shows the CPU per transaction that any relay on this stack pays before doing
any work of its own, which is the floor under rlqopt's relay.

    python -m rlqopt.bench.relay_floor LISTEN_PORT UPSTREAM_HOST UPSTREAM_PORT
"""

from __future__ import annotations

import asyncio
import socket
import sys
from typing import cast

import uvloop


class _Side(asyncio.Protocol):
    """One socket; until its peer is connected, what arrives is kept (the client's startup packet)."""

    def __init__(self) -> None:
        self.transport: asyncio.Transport | None = None
        self.peer: _Side | None = None
        self.early: list[bytes] = []

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = cast(asyncio.Transport, transport)
        self.transport.get_extra_info("socket").setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    def data_received(self, data: bytes) -> None:
        self.early.append(data)

    def connection_lost(self, exc: Exception | None) -> None:
        if self.peer is not None and self.peer.transport is not None:
            self.peer.transport.close()

    def join(self, peer: _Side) -> None:
        """From now on every chunk goes straight to `peer`, starting with what arrived before."""
        assert self.transport is not None and peer.transport is not None
        self.peer, write = peer, peer.transport.write

        def relay(data: bytes) -> None:
            write(data)

        self.data_received = relay  # type: ignore[method-assign]
        self.transport.set_protocol(self)  # uvloop caches the callback when the protocol is set
        for data in self.early:
            write(data)
        self.early.clear()


async def _serve(listen_port: int, host: str, port: int) -> None:
    loop = asyncio.get_running_loop()
    pending: set[asyncio.Task[None]] = set()

    async def connect(client: _Side) -> None:
        try:
            _, up = await loop.create_connection(_Side, host, port)
        except OSError:
            if client.transport is not None:
                client.transport.close()
            return
        up.join(client)
        client.join(up)

    class _Client(_Side):
        def connection_made(self, transport: asyncio.BaseTransport) -> None:
            super().connection_made(transport)
            task = loop.create_task(connect(self))
            pending.add(task)
            task.add_done_callback(pending.discard)

    server = await loop.create_server(_Client, "127.0.0.1", listen_port)
    await server.serve_forever()


def main(argv: list[str]) -> None:
    if len(argv) != 3:
        raise SystemExit(__doc__)
    uvloop.run(_serve(int(argv[0]), argv[1], int(argv[2])))


if __name__ == "__main__":
    main(sys.argv[1:])
