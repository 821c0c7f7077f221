"""Following a job through ``GET /jobs/{id}/events`` (server-sent events).

The server sends a ``progress`` event (the job as JobRead JSON) whenever the row changes and one
``end`` event when it has finished. A dropped or idle stream is opened again: its first event is
the job's current state, so nothing is missed.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING

import httpx

from server.schemas.jobs import JobRead
from spherelabel.progress import ProgressFn

from .errors import JobFailed, ServerUnreachable

if TYPE_CHECKING:
    from .api import Client

IDLE_S = 120.0
"""An open stream with no event for this long is opened again (a proxy may have cut it)."""
REOPENS = 1000


@dataclass(frozen=True)
class Event:
    event: str
    data: str
    id: str | None


def parse_events(lines: Iterator[str]) -> Iterator[Event]:
    """The events of a text/event-stream (fields ``event``, ``data``, ``id``; comments and
    unknown fields skipped; an event ends at a blank line)."""
    kind, ident = "message", None
    data: list[str] = []
    for line in lines:
        if not line:
            if data:
                yield Event(kind, "\n".join(data), ident)
            kind, data = "message", []
            continue
        if line.startswith(":"):
            continue
        field, _, value = line.partition(":")
        value = value.removeprefix(" ")
        if field == "event":
            kind = value
        elif field == "data":
            data.append(value)
        elif field == "id":
            ident = value


def follow_job(client: Client, job_id: int, progress: ProgressFn, *, check: bool) -> JobRead:
    last: JobRead | None = None
    for _ in range(REOPENS):
        reply = client.request(
            "GET",
            f"/jobs/{job_id}/events",
            what=f"follow job {job_id}",
            stream=True,
            headers={"Accept": "text/event-stream"},
            timeout=httpx.Timeout(30.0, read=IDLE_S),
        )
        try:
            for event in parse_events(reply.iter_lines()):
                if event.event not in ("progress", "end"):
                    continue
                last = JobRead.model_validate(json.loads(event.data))
                progress(last.progress, last.message[:60])
                if event.event == "end":
                    return _finished(last, check)
        except httpx.TransportError:
            pass  # dropped or idle: open the stream again
        finally:
            reply.close()
        if last is not None and last.status.finished:
            return _finished(last, check)
    raise ServerUnreachable(f"the event stream of job {job_id} kept dropping")


def _finished(job: JobRead, check: bool) -> JobRead:
    if check and job.status.value != "succeeded":
        reason = job.error or job.message
        raise JobFailed(f"{job.type.value} job {job.id} {job.status.value}: {reason}", job=job)
    return job
