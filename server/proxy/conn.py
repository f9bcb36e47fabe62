"""One socket as an asyncio Protocol with two modes: awaited reads while a session is set up, callbacks after.

Streams cost a task wake-up per read; a relay moving tens of thousands of small
messages a second spends most of its time there. So once a session is set up, bytes
go straight from `data_received` to the session's handler, and the coroutine-style
reads (`read_exactly`, `read_some`) are used only for startup and authentication.

Flow control is explicit: when the kernel buffer towards one side fills up, reading
from the other side pauses, so a fast producer (a COPY, a huge result) cannot make the
proxy buffer without bound. A session can pause reading for its own reasons as well
(while it waits for the optimizer); reading resumes only when no reason is left.
"""

from __future__ import annotations

import asyncio
import ssl
from collections.abc import Callable
from typing import cast


class Conn(asyncio.Protocol):
    def __init__(self) -> None:
        self.transport: asyncio.Transport | None = None
        self.peer: Conn | None = None  # whose reading to pause while our write buffer is full
        self._buf = bytearray()
        self._waiter: asyncio.Future[None] | None = None
        self._pauses: set[str] = set()
        self._writable: asyncio.Event | None = None
        self.closed: asyncio.Future[None] | None = None
        self.tls = False

    # -- asyncio.Protocol -----------------------------------------------------------

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = cast(asyncio.Transport, transport)  # uvloop's transports do not subclass asyncio's
        loop = asyncio.get_running_loop()
        self.closed = loop.create_future()
        self._writable = asyncio.Event()
        self._writable.set()

    def data_received(self, data: bytes) -> None:  # until `relay` replaces it
        self._buf += data
        self._wake()

    def eof_received(self) -> bool:
        return False  # a half-closed client is a gone client: close our side too

    def connection_lost(self, exc: Exception | None) -> None:
        if self.closed is not None and not self.closed.done():
            self.closed.set_result(None)
        if self._writable is not None:
            self._writable.set()
        self._wake()

    def pause_writing(self) -> None:
        if self._writable is not None:
            self._writable.clear()
        if self.peer is not None:
            self.peer.pause("backpressure")

    def resume_writing(self) -> None:
        if self._writable is not None:
            self._writable.set()
        if self.peer is not None:
            self.peer.resume("backpressure")

    # -- reading before the relay starts ---------------------------------------------

    def _wake(self) -> None:
        if self._waiter is not None and not self._waiter.done():
            self._waiter.set_result(None)

    @property
    def closing(self) -> bool:
        """True once the transport is closing or gone (or was never made): writes to it are dropped."""
        return self.transport is None or self.transport.is_closing()

    @property
    def is_closed(self) -> bool:
        return self.closed is not None and self.closed.done()

    async def _more(self, timeout_s: float | None) -> None:
        if self.is_closed:
            raise ConnectionResetError("connection closed")
        self._waiter = asyncio.get_running_loop().create_future()
        try:
            await asyncio.wait_for(self._waiter, timeout_s)
        finally:
            self._waiter = None

    async def read_exactly(self, n: int, timeout_s: float | None = None) -> bytes:
        """Exactly `n` bytes; ConnectionResetError if the peer closes first, TimeoutError after `timeout_s`."""
        while len(self._buf) < n:
            await self._more(timeout_s)
        data = bytes(self._buf[:n])
        del self._buf[:n]
        return data

    async def read_some(self, timeout_s: float | None = None) -> bytes:
        """Whatever has arrived (waiting for at least one byte); b"" once the peer has closed."""
        while not self._buf:
            if self.is_closed:
                return b""
            await self._more(timeout_s)
        data = bytes(self._buf)
        self._buf.clear()
        return data

    def relay(self, on_data: Callable[[bytes], None]) -> None:
        """From now on hand every received chunk to `on_data`, starting with anything already buffered.

        `on_data` becomes this protocol's own `data_received`, and the transport is told
        again, because uvloop caches the bound method when the protocol is set: that takes
        one Python call per received chunk off the relay's hot path.
        """
        self.data_received = on_data  # type: ignore[method-assign,assignment]
        if self.transport is not None:
            self.transport.set_protocol(self)
        if self._buf:
            leftover = bytes(self._buf)
            self._buf.clear()
            on_data(leftover)

    # -- writing and control ----------------------------------------------------------

    def write(self, data: bytes) -> None:
        if not self.closing:
            self.transport.write(data)  # type: ignore[union-attr]

    async def drain(self) -> None:
        if self._writable is not None:
            await self._writable.wait()

    def pause(self, reason: str) -> None:
        if not self._pauses and self.transport is not None and not self.transport.is_closing():
            self.transport.pause_reading()
        self._pauses.add(reason)

    def resume(self, reason: str) -> None:
        self._pauses.discard(reason)
        if not self._pauses and self.transport is not None and not self.transport.is_closing():
            self.transport.resume_reading()

    async def start_tls(self, context: ssl.SSLContext) -> None:
        assert self.transport is not None
        loop = asyncio.get_running_loop()
        upgraded = await loop.start_tls(self.transport, self, context, server_side=True)
        if upgraded is None:
            raise ConnectionResetError("TLS handshake did not complete")
        self.transport = cast(asyncio.Transport, upgraded)
        self.tls = True

    def handoff_fd(self) -> int | None:
        """The socket's descriptor if another thread may relay it raw now, else None.

        That needs a plain socket (TLS bytes are the SSL object's), open, read by nobody
        else (no pause of our own is active) and with nothing left in our write buffer.
        """
        transport = self.transport
        if self.tls or self._pauses or transport is None or transport.is_closing():
            return None
        if transport.get_write_buffer_size():
            return None
        sock = transport.get_extra_info("socket")
        return None if sock is None else int(sock.fileno())

    def close(self) -> None:
        if self.transport is not None and not self.transport.is_closing():
            self.transport.close()

    async def wait_closed(self, timeout_s: float = 1.0) -> None:
        if self.closed is not None:
            try:
                await asyncio.wait_for(asyncio.shield(self.closed), timeout_s)
            except TimeoutError:
                if self.transport is not None:
                    self.transport.abort()
