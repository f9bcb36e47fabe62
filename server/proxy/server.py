"""The listening side: accept a connection, negotiate SSL, route startup/cancel, run one session.

Every connection is its own task and its own upstream connection; a session that fails
(bad bytes, lost upstream, a bug) ends only itself, never the listener or other sessions.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import ssl
import struct
import sys
import threading
from collections.abc import Callable, Coroutine, Iterator
from typing import TYPE_CHECKING, Any

from rlqopt.server.proxy import offload, wire
from rlqopt.server.proxy.cancel import CancelRegistry
from rlqopt.server.proxy.config import ProxyConfig
from rlqopt.server.proxy.conn import Conn
from rlqopt.server.proxy.guard.policy import Guard, GuardConfig
from rlqopt.server.proxy.guard.recorder import Recorder
from rlqopt.server.proxy.metrics import ProxyMetrics
from rlqopt.server.proxy.offload import RelayOffload
from rlqopt.server.proxy.planning.interceptor import Interceptor
from rlqopt.server.proxy.planning.rewriter import Rewriter
from rlqopt.server.proxy.postgres.session import PostgresSession
from rlqopt.server.proxy.wire import ProtocolViolation

if TYPE_CHECKING:
    from rlqopt.server.proxy.duckdb.session import DuckBackend

log = logging.getLogger("rlqopt.proxy")

# The longest the relay waits for the interpreter lock while another thread of the process runs Python: a first
# execution's background planning (the planner, the arm model), an embedding service's handlers. CPython hands the
# lock over only every switch interval (5 ms by default), and a relay that waits that long per message adds it to
# every statement relayed meanwhile, several times over on a query of a few milliseconds.
SWITCH_INTERVAL_S = 0.0005


class _ClientConn(Conn):
    """An accepted client socket; each one starts its own session task."""

    def __init__(self, start: Callable[[Conn], Coroutine[Any, Any, None]]) -> None:
        super().__init__()
        self._start = start

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        super().connection_made(transport)
        asyncio.get_running_loop().create_task(self._start(self))


class ProxyServer:
    def __init__(
        self,
        config: ProxyConfig,
        *,
        rewriter: Rewriter | None = None,
        metrics: ProxyMetrics | None = None,
        recorder: Callable[[Guard | None], Recorder] | None = None,
    ):
        """`recorder` builds the capture and guard-state writer for this server's guard (none: kept in memory)."""
        self.config = config
        self.metrics = metrics or ProxyMetrics()
        self.registry = CancelRegistry()
        self._rewriter = rewriter
        self._interceptor: Interceptor | None = None
        self.guard: Guard | None = None
        if rewriter is not None and config.intercept:
            if config.guard:
                self.guard = Guard(GuardConfig(explore_share=config.guard_explore_share))
                self.metrics.guard = self.guard.report
            self._interceptor = Interceptor(
                rewriter, self.metrics, budget_s=config.planning_budget_s, dialect=config.backend,
                cache_size=config.rewrite_cache_size, guard=self.guard,
                recorder=recorder(self.guard) if recorder is not None else None,
            )  # fmt: skip
        self._tls = self._tls_context(config)
        self._server: asyncio.Server | None = None
        self._sessions: set[asyncio.Task[None]] = set()
        self._duck: DuckBackend | None = None  # the embedded backend, opened on start
        self._offload: RelayOffload | None = None  # the C relay thread, started on start

    @staticmethod
    def _tls_context(config: ProxyConfig) -> ssl.SSLContext | None:
        if config.tls_cert is None or config.tls_key is None:
            return None
        context = ssl.create_default_context(ssl.Purpose.CLIENT_AUTH)
        context.load_cert_chain(str(config.tls_cert), str(config.tls_key))
        return context

    @property
    def port(self) -> int:
        if self._server is None:
            raise RuntimeError("the proxy is not listening")
        return int(self._server.sockets[0].getsockname()[1])

    async def start(self) -> None:
        """Listen (and open the embedded backend or the C relay thread); the process's switch interval is lowered
        to `SWITCH_INTERVAL_S` if it was longer."""
        sys.setswitchinterval(min(sys.getswitchinterval(), SWITCH_INTERVAL_S))
        if self.config.backend == "duckdb":
            from rlqopt.server.proxy.duckdb.session import DuckBackend

            assert self.config.duckdb_path is not None
            self._duck = DuckBackend(
                self.config.duckdb_path,
                interceptor=self._interceptor,
                metrics=self.metrics,
                auth=self.config.duck_auth,
                external_access=self.config.duck_external_access,
                max_message_bytes=self.config.max_message_bytes,
                message_timeout_s=self.config.message_timeout_s,
            )
        loop = asyncio.get_running_loop()
        if self.config.backend == "postgres" and self.config.c_relay:
            if offload.UNAVAILABLE is not None:
                log.warning("%s: every session is relayed in Python (same results, more CPU)", offload.UNAVAILABLE)
            else:
                self._offload = offload.RelayOffload(self.config.max_message_bytes)
                self._offload.start(loop)
                self.metrics.relay = self._offload.counters
        self._server = await loop.create_server(
            lambda: _ClientConn(self._accept), self.config.listen_host, self.config.listen_port
        )
        log.info(
            "rlqopt proxy listening on %s:%d (%s backend, C relay %s, %s event loop)",
            self.config.listen_host,
            self.port,
            self.config.backend,
            "on" if self._offload is not None else "off",
            type(loop).__module__.split(".")[0],  # "uvloop" or "asyncio": the relay's speed depends on it
        )

    async def stop(self) -> None:
        if self._server is not None:
            self._server.close()
        for task in list(self._sessions):
            task.cancel()
        if self._sessions:
            await asyncio.wait(self._sessions, timeout=5)
        if self._server is not None:
            with contextlib.suppress(Exception):
                await asyncio.wait_for(self._server.wait_closed(), 5)
        if self._offload is not None:
            self._offload.stop()
        if self._interceptor is not None:
            self._interceptor.close()
        close = getattr(self._rewriter, "close", None)  # the Rewriter protocol does not require one
        if close is not None:
            close()  # e.g. PlanQueryRewriter's statistics connections, which outlive every session
        if self._duck is not None:
            self._duck.close()

    async def serve_forever(self, on_listening: Callable[[int], None] | None = None) -> None:
        """Serve until cancelled; `on_listening` gets the bound port once it is known (`listen_port=0` picks one)."""
        await self.start()
        assert self._server is not None
        if on_listening is not None:
            on_listening(self.port)
        try:
            await self._server.serve_forever()
        finally:
            await self.stop()

    # -- one connection -------------------------------------------------------------

    async def _accept(self, client: Conn) -> None:
        task = asyncio.current_task()
        assert task is not None
        self._sessions.add(task)
        try:
            await self._connection(client)
        except (ConnectionError, asyncio.IncompleteReadError):
            pass
        except asyncio.CancelledError:
            pass  # the proxy is stopping; this task is the top of its connection
        except ProtocolViolation as exc:
            self.metrics.add(errors=1)
            log.warning("rejected connection: %s", exc)
            client.write(wire.error_response(str(exc), severity="FATAL"))
        except Exception:
            self.metrics.add(errors=1)
            log.exception("connection failed")
        finally:
            self._sessions.discard(task)
            client.close()
            await client.wait_closed()

    async def _startup_packet(self, client: Conn) -> tuple[int, bytes, bytes]:
        """(protocol code, body after the code, raw packet), read within the message timeout."""
        timeout = self.config.message_timeout_s
        try:
            header = await client.read_exactly(4, timeout)
            length = wire.parse_startup_header(header)
            body = await client.read_exactly(length - 4, timeout)
        except TimeoutError:
            raise ProtocolViolation(f"no complete startup packet within {timeout:g}s") from None
        (code,) = struct.unpack_from("!I", body)
        return code, body[4:], header + body

    async def _connection(self, client: Conn) -> None:
        code, body, raw = await self._startup_packet(client)
        if code == wire.SSL_REQUEST:
            client.write(b"N" if self._tls is None else b"S")
            if self._tls is not None:
                await client.start_tls(self._tls)
            code, body, raw = await self._startup_packet(client)
        if code == wire.GSSENC_REQUEST:
            client.write(b"N")
            code, body, raw = await self._startup_packet(client)
        if code == wire.CANCEL_REQUEST:
            await self._cancel(body)
            return
        if code != wire.PROTOCOL_V3:
            major, minor = code >> 16, code & 0xFFFF
            raise ProtocolViolation(f"unsupported frontend protocol {major}.{minor}: rlqopt speaks 3.0")
        params = wire.parse_startup_params(body)
        self.metrics.add(sessions_opened=1, sessions_active=1)
        try:
            if self._duck is not None:
                await self._duck.serve(client, params, self.registry)
            else:
                await PostgresSession(
                    client,
                    raw,
                    params,
                    upstream=(self.config.upstream_host, self.config.upstream_port),
                    metrics=self.metrics,
                    registry=self.registry,
                    interceptor=self._interceptor,
                    max_message_bytes=self.config.max_message_bytes,
                    message_timeout_s=self.config.message_timeout_s,
                    connect_timeout_s=self.config.connect_timeout_s,
                    offload=self._offload,
                ).run()
        finally:
            self.metrics.add(sessions_active=-1)

    async def _cancel(self, body: bytes) -> None:
        if len(body) != 8:
            raise ProtocolViolation("CancelRequest must carry exactly a process id and a secret key")
        pid, secret = struct.unpack("!II", body)
        action = self.registry.lookup(pid, secret)
        if action is None:
            log.info("cancel request for an unknown key ignored")  # PostgreSQL also answers nothing
            return
        self.metrics.add(cancels=1)
        await action()


def new_event_loop() -> asyncio.AbstractEventLoop:
    """uvloop when installed (the relay spends most of its time in the event loop), else asyncio's own."""
    try:
        import uvloop
    except ImportError:
        return asyncio.new_event_loop()
    return uvloop.new_event_loop()


@contextlib.contextmanager
def running_in_thread(server: ProxyServer) -> Iterator[ProxyServer]:
    """Run `server` on its own event loop in a daemon thread; for tests and embedding next to sync code."""
    loop = new_event_loop()
    ready = threading.Event()
    failure: list[BaseException] = []

    def main() -> None:
        asyncio.set_event_loop(loop)
        try:
            loop.run_until_complete(server.start())
        except BaseException as exc:
            failure.append(exc)
            ready.set()
            return
        ready.set()
        loop.run_forever()
        loop.run_until_complete(server.stop())
        loop.close()

    thread = threading.Thread(target=main, name="rlqopt-proxy", daemon=True)
    thread.start()
    ready.wait()
    if failure:
        raise failure[0]
    try:
        yield server
    finally:
        loop.call_soon_threadsafe(loop.stop)
        thread.join(timeout=10)
