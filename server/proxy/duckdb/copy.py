"""COPY FROM STDIN and TO STDOUT on a DuckDB session, over the wire.

Apart from the protocols because COPY is a conversation of its own inside a simple Query: it
reads the client's data frames itself and sends rows in batches, waiting for the client between them.
"""

from __future__ import annotations

import functools

from rlqopt.server.proxy import wire
from rlqopt.server.proxy.duckdb import copy_format
from rlqopt.server.proxy.duckdb import results as duck_results
from rlqopt.server.proxy.duckdb.copy_command import CopyCommand
from rlqopt.server.proxy.duckdb.errors import SQLFailure
from rlqopt.server.proxy.duckdb.execute import SessionExecution
from rlqopt.server.proxy.duckdb.plan import Plan, Result

_COPY_OUT_ROWS = 4096  # CopyData messages sent between waits for the client to take them


class CopyHandling(SessionExecution):
    async def _copy(self, command: CopyCommand, out: list[bytes]) -> Result:
        """COPY FROM STDIN or TO STDOUT, over the wire; `out` (the Query's answers so far) is sent on the way."""
        self._b._metrics.add(queries=1)
        return await (self._copy_in(command, out) if command.into else self._copy_out(command, out))

    async def _copy_out(self, command: CopyCommand, out: list[bytes]) -> Result:
        writer = copy_format.RowWriter(command.format)
        result = await self._run(Plan(command.rows_sql, "SELECT"), [], encode=duck_results.Encoding(cells=writer.row))
        columns = result.columns or []
        out.append(copy_format.copy_out_response(len(columns)))
        if command.format.header:
            out.append(writer.header([c.name for c in columns]))
        for start in range(0, len(result.rows), _COPY_OUT_ROWS):
            out.extend(result.rows[start : start + _COPY_OUT_ROWS])
            await self._flush(out)
        out.append(copy_format.COPY_DONE)
        return Result(None, [], f"COPY {len(result.rows)}")

    async def _copy_in(self, command: CopyCommand, out: list[bytes]) -> Result:
        """Insert the client's rows batch by batch, in one transaction: a CopyFail or an error leaves none.

        No lock is held while the client's data is awaited, so a slow client holds up no other session.
        """
        columns = await self._in_worker(functools.partial(self._b.copy_columns, command=command))
        if not self._in_block:
            await self._begin_implicit()  # committed or rolled back with the rest of the Query
        out.append(copy_format.copy_in_response(columns))
        await self._flush(out)
        batcher = copy_format.Batcher(command.format)
        rows, first, ended = 0, True, False
        while True:
            frame = await self._next_frame()
            if frame is None:
                raise ConnectionResetError("the client went away during COPY FROM STDIN")
            if frame.type == b"f":
                raise SQLFailure(f"COPY from stdin failed: {wire.query_text(frame.body)}", "57014")
            if frame.type in b"HS":
                continue  # PostgreSQL ignores Flush and Sync during COPY
            if frame.type not in b"dc":
                raise SQLFailure(f"unexpected message type 0x{frame.type[0]:02X} during COPY from stdin", "08P01")
            batch = batcher.feed(frame.body) if frame.type == b"d" else batcher.finish()
            if batch and not ended:
                job = functools.partial(self._b.copy_batch, command=command, columns=columns, data=batch, first=first)
                inserted, ended = await self._in_worker(job)
                rows, first = rows + inserted, False
            if frame.type == b"c":
                return Result(None, [], f"COPY {rows}")
