"""The reaper: what makes the jobs table, not the queue, the source of truth.

Each sweep (at worker startup and every ``sweep_s`` while it runs; any number of workers may
sweep at once):

1. A running job whose heartbeat is older than ``stale_after_s`` lost its worker (SIGKILL, a
   crash, a lost machine). It goes back to queued and onto the queue (tasks are idempotent) while
   it has had fewer than ``max_attempts`` runs, else it fails with the reason; an ingest's scan
   fails with it, a member's parent training is settled. A train job whose members still run is
   not lost: they carry it. Each change is a conditional UPDATE on the heartbeat that was seen,
   so of several sweepers one acts.
2. A queued job the queue does not hold (its task was lost, or the API did not enqueue it) is
   enqueued.
3. With a retrain policy (``workers.policy``) a due project gets a train job.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from datetime import timedelta
from typing import TYPE_CHECKING

import sqlalchemy as sa

from contracts.queue import enqueue, queued_job_ids
from server.db import Job, JobStatus, JobType, Scan, ScanStatus, utcnow
from server.db.session import begin_write, rows_affected

from . import job_rows
from .context import WorkerContext
from .member_jobs import child_ids, is_member
from .policy import maybe_retrain, project_ids
from .training import settle

if TYPE_CHECKING:
    from huey import Huey

log = logging.getLogger("spherelabel.worker")


@dataclass
class SweepReport:
    requeued: list[int] = field(default_factory=list)
    failed: list[int] = field(default_factory=list)
    enqueued: list[int] = field(default_factory=list)
    retrains: list[int] = field(default_factory=list)


def _lost(job: Job) -> str:
    last = "never" if job.heartbeat_at is None else job.heartbeat_at.strftime("%H:%M:%S UTC")
    return f"worker {job.worker or '?'} stopped heartbeating (last {last})"


def _carried_by_members(session: sa.orm.Session, job: Job) -> bool:
    if job.type is not JobType.train or is_member(job) or "members" not in job.result:
        return False
    children = [session.get(Job, i) for i in child_ids(job)]
    return any(c is not None and not c.status.finished for c in children)


def reap(ctx: WorkerContext, huey: Huey, report: SweepReport) -> None:
    """Step 1 of the module docstring."""
    cfg = ctx.config
    cutoff = utcnow() - timedelta(seconds=cfg.stale_after_s)
    with ctx.db.session_factory() as session:
        stale = list(
            session.scalars(
                sa.select(Job).where(Job.status == JobStatus.running, Job.heartbeat_at < cutoff)
            )
        )
        for job in stale:
            if _carried_by_members(session, job):
                continue
            why = _lost(job)
            retry = job.attempts < cfg.max_attempts
            values: dict[str, object]
            if retry:
                values = {
                    "status": JobStatus.queued,
                    "worker": None,
                    "message": f"{why}; queued again (attempt {job.attempts + 1}"
                    f" of {cfg.max_attempts})",
                }
            else:
                why = f"{why} on attempt {job.attempts} of {cfg.max_attempts}: given up"
                values = {
                    "status": JobStatus.failed,
                    "finished_at": utcnow(),
                    "message": why[:500],
                    "error": why,
                }
            begin_write(session)
            res = session.execute(
                sa.update(Job)
                .where(
                    Job.id == job.id,
                    Job.status == JobStatus.running,
                    Job.heartbeat_at == job.heartbeat_at,
                )
                .values(**values)
            )
            if rows_affected(res) and not retry and job.type in (JobType.ingest, JobType.features):
                session.execute(
                    sa.update(Scan)
                    .where(Scan.id == job.scan_id, Scan.status == ScanStatus.processing)
                    .values(status=ScanStatus.failed, error=why)
                )
            session.commit()
            if not rows_affected(res):
                continue  # it beat meanwhile, or another sweeper acted
            job_rows.append_log(session, job_id=job.id, text=str(values["message"]))
            log.warning("job %s: %s", job.id, values["message"])
            if retry:
                enqueue(huey, job.id)
                report.requeued.append(job.id)
            else:
                report.failed.append(job.id)
                if is_member(job):
                    settle(ctx, int(job.payload["parent_job_id"]), may_join=False)


def sweep(ctx: WorkerContext, huey: Huey) -> SweepReport:
    """One sweep (module docstring); ``huey`` is the sweeper's own queue handle."""
    report = SweepReport()
    reap(ctx, huey, report)
    pending = queued_job_ids(huey)
    with ctx.db.session_factory() as session:
        queued = list(session.scalars(sa.select(Job.id).where(Job.status == JobStatus.queued)))
    for job_id in queued:
        if job_id not in pending and job_id not in report.requeued:
            enqueue(huey, job_id)
            report.enqueued.append(job_id)
    if ctx.config.retrain.enabled:
        with ctx.db.session_factory() as session:
            for project_id in project_ids(session):
                job = maybe_retrain(session, project_id, ctx.config.retrain)
                if job is not None:
                    log.info("project %s: %s (job %s)", project_id, job.message, job.id)
                    enqueue(huey, job.id)
                    report.retrains.append(job.id)
    return report
