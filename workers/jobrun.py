"""One job being run by this worker: claim, heartbeat, progress and log, cancel, final status.

``JobRun`` keeps the job row current. A daemon thread heartbeats the row every
``heartbeat_s`` (``UPDATE … WHERE status = 'running' AND worker = <me>``) and reads the cancel
flag (the job's own, and its parent's for an ensemble member); if no row matches, another worker
has taken the job over (the reaper re-queued it) or it was deleted, and this run stops without
writing anything more. Cancelling is cooperative: ``progress`` and ``check`` raise
``JobCancelled``; training reports progress after every batch and inference after every member
of every scan, so a cancel takes effect within one training step or one forward pass. A body
that is about to store its results calls ``storing``: a cancel requested after that is too late
(the job succeeds with what it stored), losing the row still stops it.

Outcomes: the body returns a result (succeeded); raises ``JobFailed`` or a ``SphereLabelError``
(failed with that message); ``JobCancelled`` (cancelled); another exception (failed with the
traceback); a ``KeyboardInterrupt`` — Huey's SIGTERM in a process worker — puts the row back to
queued and on the queue for another worker. A body that must undo or mark something of its own
when it does not succeed (ingest marks its scan failed) catches, does so and re-raises.
"""

from __future__ import annotations

import logging
import threading
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import sqlalchemy as sa

from server.db import Job, JobStatus, utcnow
from server.db.session import begin_write, rows_affected
from server.services import jobs as jobs_service
from spherelabel.errors import SphereLabelError

from . import job_rows
from .context import WorkerContext

log = logging.getLogger("spherelabel.worker")
REQUEUE_DELAY_S = 3.0


class JobCancelled(Exception):
    """A cancel was requested (of the job or of its parent)."""


class JobLost(Exception):
    """The row is no longer this worker's: re-queued to another worker, finished, or deleted."""


class JobFailed(Exception):
    """A clean failure: the message says why (bad input, deleted scan, no labels)."""


@dataclass
class Outcome:
    """How a job body ended: its result, or ``detached`` when children carry it on.

    ``follow_up``: ids of queued jobs the body added (committed), put on the queue once this job
    is recorded succeeded (ingest's predict job).
    """

    result: dict[str, Any]
    message: str = "done"
    detached: bool = False
    follow_up: Sequence[int] = ()


Body = Callable[["JobRun", Job], Outcome]


class JobRun:
    """The run of job ``job_id`` in this thread (see the module docstring)."""

    def __init__(
        self,
        ctx: WorkerContext,
        job_id: int,
        *,
        parent_id: int | None = None,
        siblings: Sequence[int] = (),
    ) -> None:
        self.ctx = ctx
        self.job_id = job_id
        self.parent_id = parent_id
        self.siblings = list(siblings)
        self.worker = ctx.name
        self.cancelled = threading.Event()
        self.lost = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._last_report = 0.0
        self._storing = False

    # -- ownership ----------------------------------------------------------------------------
    def claim(self) -> bool:
        """queued -> running for this worker; False if the job is not queued (taken, done)."""
        with self.ctx.db.session_factory() as session:
            return job_rows.start_job(session, job_id=self.job_id, worker=self.worker)

    def adopt(self) -> bool:
        """Take over a running row (the join step of a training): False if it is not running."""
        with self.ctx.db.session_factory() as session:
            begin_write(session)
            res = session.execute(
                sa.update(Job)
                .where(Job.id == self.job_id, Job.status == JobStatus.running)
                .values(worker=self.worker, heartbeat_at=utcnow())
            )
            session.commit()
            return rows_affected(res) == 1

    def __enter__(self) -> JobRun:
        self._thread = threading.Thread(
            target=self._heartbeat_loop, name=f"heartbeat-{self.job_id}", daemon=True
        )
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=10)

    # -- heartbeat ----------------------------------------------------------------------------
    def _heartbeat_loop(self) -> None:
        while not self._stop.wait(self.ctx.config.heartbeat_s):
            try:
                self.beat()
            except Exception:  # a database hiccup must not kill the run; the next beat retries
                log.exception("heartbeat of job %s failed", self.job_id)

    def beat(self) -> None:
        """Refresh the heartbeat; note a cancel request or the loss of the row."""
        now = utcnow()
        with self.ctx.db.session_factory() as session:
            begin_write(session)
            res = session.execute(
                sa.update(Job)
                .where(
                    Job.id == self.job_id,
                    Job.status == JobStatus.running,
                    Job.worker == self.worker,
                )
                .values(heartbeat_at=now)
            )
            if rows_affected(res) == 0:
                self.lost.set()
            if self.parent_id is not None:
                mean = session.scalar(
                    sa.select(sa.func.avg(Job.progress)).where(Job.id.in_(self.siblings))
                )
                session.execute(
                    sa.update(Job)
                    .where(Job.id == self.parent_id, Job.status == JobStatus.running)
                    .values(heartbeat_at=now, progress=0.95 * float(mean or 0.0))
                )
            ids = [self.job_id] + ([self.parent_id] if self.parent_id is not None else [])
            flags = session.scalars(sa.select(Job.cancel_requested).where(Job.id.in_(ids)))
            if any(flags):
                self.cancelled.set()
            session.commit()

    def check(self) -> None:
        """Raise JobLost / JobCancelled if the run must stop."""
        if self.lost.is_set():
            raise JobLost(f"job {self.job_id} is no longer run by {self.worker}")
        if self.cancelled.is_set() and not self._storing:
            raise JobCancelled(f"job {self.job_id} was cancelled")

    def storing(self) -> None:
        """The body stores its results now: a last check, then cancel requests are too late."""
        self.check()
        self._storing = True

    # -- reporting ----------------------------------------------------------------------------
    def progress(self, fraction: float, message: str) -> None:
        """A ProgressFn: throttled writes of progress (also a heartbeat); raises on cancel."""
        self.check()
        now = time.monotonic()
        if now - self._last_report >= self.ctx.config.progress_every_s or fraction >= 1.0:
            self._last_report = now
            with self.ctx.db.session_factory() as session:
                if job_rows.report_progress(
                    session,
                    job_id=self.job_id,
                    fraction=fraction,
                    message=message,
                    worker=self.worker,
                ):
                    self.cancelled.set()
            self.check()

    def log(self, text: str) -> None:
        """Append a time-stamped line to the job's log."""
        with self.ctx.db.session_factory() as session:
            job_rows.append_log(
                session, job_id=self.job_id, text=f"{time.strftime('%H:%M:%S')} {text}"
            )

    def finish(
        self,
        status: JobStatus,
        *,
        message: str = "",
        result: dict[str, Any] | None = None,
        error: str | None = None,
    ) -> None:
        with self.ctx.db.session_factory() as session:
            job_rows.finish_job(
                session,
                job_id=self.job_id,
                status=status,
                message=message,
                result=result,
                error=error,
                worker=self.worker,
            )

    def requeue(self, why: str) -> bool:
        """running -> queued (if still ours) and back on the queue; False if it was not ours.

        The task waits a few seconds in the schedule: this worker is shutting down and must not
        take the job again before it exits.
        """
        with self.ctx.db.session_factory() as session:
            begin_write(session)
            res = session.execute(
                sa.update(Job)
                .where(
                    Job.id == self.job_id,
                    Job.status == JobStatus.running,
                    Job.worker == self.worker,
                )
                .values(status=JobStatus.queued, worker=None, message=why[:500])
            )
            session.commit()
        if rows_affected(res) == 0:
            return False
        self.log(why)
        self.ctx.enqueue(self.job_id, delay_s=REQUEUE_DELAY_S)
        return True


def execute(run: JobRun, body: Body) -> None:
    """Run ``body`` inside the claimed ``run`` and record how it ended (module docstring)."""
    with run.ctx.db.session_factory() as session:
        job = jobs_service.get_job(session, job_id=run.job_id)
    try:
        with run:
            run.beat()  # a cancel of the parent, requested before this run started
            run.check()
            outcome = body(run, job)
            run.check()
    except JobLost as exc:
        log.warning("%s", exc)
    except JobCancelled:
        run.log("cancelled on request")
        run.finish(JobStatus.cancelled, message="cancelled")
    except (JobFailed, SphereLabelError) as exc:
        run.log(f"failed: {exc}")
        run.finish(JobStatus.failed, message=str(exc)[:500], error=str(exc))
    except KeyboardInterrupt:
        run.requeue("interrupted by a worker shutdown; queued again")
        raise
    except Exception as exc:
        log.exception("job %s failed", run.job_id)
        run.finish(
            JobStatus.failed,
            message=f"{type(exc).__name__}: {exc}"[:500],
            error=traceback.format_exc(),
        )
    else:
        if not outcome.detached:
            run.finish(JobStatus.succeeded, message=outcome.message, result=outcome.result)
            for job_id in outcome.follow_up:
                run.ctx.enqueue(job_id)
