"""Cancel keys: the BackendKeyData the proxy hands out, mapped to how to cancel that session's work.

Clients only ever see proxy-made keys, so a CancelRequest for one session can only
reach that session's backend, and upstream keys never leave the proxy.
"""

from __future__ import annotations

import asyncio
import contextlib
import secrets
from collections.abc import Awaitable, Callable

from rlqopt.server.proxy import wire

CancelAction = Callable[[], Awaitable[None]]


class CancelRegistry:
    def __init__(self) -> None:
        self._actions: dict[tuple[int, int], CancelAction] = {}

    def register(self, action: CancelAction) -> tuple[int, int]:
        while True:
            key = (secrets.randbits(31), secrets.randbits(32))
            if key not in self._actions:
                self._actions[key] = action
                return key

    def lookup(self, pid: int, secret: int) -> CancelAction | None:
        return self._actions.get((pid, secret))

    def drop(self, key: tuple[int, int] | None) -> None:
        if key is not None:
            self._actions.pop(key, None)


def upstream_cancel(host: str, port: int, pid: int, secret: int, timeout_s: float) -> CancelAction:
    """An action that sends PostgreSQL its own CancelRequest for backend (`pid`, `secret`)."""

    async def cancel() -> None:
        _, writer = await asyncio.wait_for(asyncio.open_connection(host, port), timeout_s)
        try:
            writer.write(wire.cancel_request(pid, secret))
            await writer.drain()
        finally:
            writer.close()
            with contextlib.suppress(Exception):
                await asyncio.wait_for(writer.wait_closed(), timeout_s)

    return cancel
