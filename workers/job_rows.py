"""The workers' side of the job status protocol, on the ``jobs`` rows.

A worker moves a row ``queued -> running -> succeeded | failed | cancelled`` with conditional
UPDATEs, so two workers never run one job; progress is also the heartbeat, and a running row
whose heartbeat went stale (its worker died: queues deliver at most once) goes back to queued or
fails. ``contracts.jobs.JobStatus`` names the states.
"""

from __future__ import annotations

import os
import socket
from datetime import timedelta
from typing import Any

import sqlalchemy as sa
from sqlalchemy.orm import Session

from server.db import Job, JobStatus, utcnow
from server.db.session import begin_write, rows_affected
from server.services.jobs import get_job

_LOG_LIMIT = 200_000  # characters of log kept per job (the tail)


def worker_name() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def start_job(session: Session, *, job_id: int, worker: str | None = None) -> bool:
    """Claim a queued job for this worker; False if it is not queued (cancelled, taken, done)."""
    begin_write(session)
    now = utcnow()
    res = session.execute(
        sa.update(Job)
        .where(Job.id == job_id, Job.status == JobStatus.queued)
        .values(
            status=JobStatus.running,
            started_at=now,
            heartbeat_at=now,
            worker=worker or worker_name(),
            attempts=Job.attempts + 1,
            progress=0.0,
        )
    )
    session.commit()
    return bool(rows_affected(res))


def _running(job_id: int, worker: str | None) -> sa.ColumnElement[bool]:
    """The job is running (and, with ``worker``, run by that worker)."""
    cond = (Job.id == job_id) & (Job.status == JobStatus.running)
    return cond if worker is None else cond & (Job.worker == worker)


def report_progress(
    session: Session, *, job_id: int, fraction: float, message: str, worker: str | None = None
) -> bool:
    """Record progress (also the heartbeat); returns whether a cancel was requested.

    With ``worker`` only that worker's run is updated: one the reaper gave up on (a paused VM
    that wakes up) cannot overwrite the job another worker runs now.
    """
    begin_write(session)
    session.execute(
        sa.update(Job)
        .where(_running(job_id, worker))
        .values(progress=min(max(fraction, 0.0), 1.0), message=message[:500], heartbeat_at=utcnow())
    )
    cancel = session.scalar(sa.select(Job.cancel_requested).where(Job.id == job_id))
    session.commit()
    return bool(cancel)


def append_log(session: Session, *, job_id: int, text: str) -> None:
    begin_write(session)
    job = get_job(session, job_id=job_id)
    job.log = (job.log + text.rstrip("\n") + "\n")[-_LOG_LIMIT:]
    session.commit()


def finish_job(
    session: Session,
    *,
    job_id: int,
    status: JobStatus,
    message: str = "",
    result: dict[str, Any] | None = None,
    error: str | None = None,
    worker: str | None = None,
) -> bool:
    """Move a running job to a final status; False if it was not running (or, with ``worker``,
    is run by another worker now)."""
    if not status.finished:
        raise ValueError(f"{status} is not a final status")
    begin_write(session)
    values: dict[str, Any] = {"status": status, "finished_at": utcnow(), "message": message[:500]}
    if status is JobStatus.succeeded:
        values["progress"] = 1.0
    if result is not None:
        values["result"] = result
    if error is not None:
        values["error"] = error
    res = session.execute(sa.update(Job).where(_running(job_id, worker)).values(**values))
    session.commit()
    return bool(rows_affected(res))


def requeue_stale(
    session: Session, *, stale_after_s: float, max_attempts: int = 3
) -> tuple[list[int], list[int]]:
    """Running jobs whose heartbeat is older than ``stale_after_s`` (their worker died: queues
    deliver at most once): back to queued while attempts remain, else failed. Returns the ids
    (requeued, failed); the caller re-enqueues the requeued ones."""
    cutoff = utcnow() - timedelta(seconds=stale_after_s)
    stale = (Job.status == JobStatus.running) & (Job.heartbeat_at < cutoff)
    begin_write(session)
    ids = session.execute(sa.select(Job.id, Job.attempts).where(stale)).all()
    again = [i for i, n in ids if n < max_attempts]
    dead = [i for i, n in ids if n >= max_attempts]
    if again:
        session.execute(
            sa.update(Job)
            .where(Job.id.in_(again), stale)
            .values(status=JobStatus.queued, worker=None, message="requeued: heartbeat lost")
        )
    if dead:
        session.execute(
            sa.update(Job)
            .where(Job.id.in_(dead), stale)
            .values(
                status=JobStatus.failed,
                finished_at=utcnow(),
                error=f"heartbeat lost {max_attempts} times",
                message="failed: heartbeat lost",
            )
        )
    session.commit()
    return again, dead
