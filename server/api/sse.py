"""Server-sent events for a job's progress, read from the events table (so any API replica can serve them).

The stream replays from `Last-Event-ID` (the event's seq), then polls for new events until the job
is finished and every event has been sent.
"""

from __future__ import annotations

import asyncio
import json
import uuid
from collections.abc import AsyncIterator

from starlette.concurrency import run_in_threadpool

from rlqopt.server.jobs.store import JobStore


def format_event(seq: int, kind: str, data: object) -> str:
    return f"id: {seq}\nevent: {kind}\ndata: {json.dumps(data, default=str)}\n\n"


async def job_events(
    store: JobStore, job_id: uuid.UUID, *, after: int = 0, poll_s: float = 0.5, keepalive_s: float = 15.0
) -> AsyncIterator[str]:
    idle = 0.0
    while True:
        events = await run_in_threadpool(store.events_after, job_id, after)
        for event in events:
            after = event.seq
            yield format_event(event.seq, event.kind, {**event.data, "at": event.at.isoformat()})
        if events:
            idle = 0.0
            continue
        job = await run_in_threadpool(store.get, job_id)
        if job is None or job.terminal:
            # The final status event is written right after the status changes, so one last read catches it.
            for event in await run_in_threadpool(store.events_after, job_id, after):
                yield format_event(event.seq, event.kind, {**event.data, "at": event.at.isoformat()})
            return
        await asyncio.sleep(poll_s)
        idle += poll_s
        if idle >= keepalive_s:
            idle = 0.0
            yield ": keep-alive\n\n"
