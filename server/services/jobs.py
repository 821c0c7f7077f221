"""Jobs as the API handles them: submit (a row in ``jobs``, then the queue), list, cancel.

The row is the source of truth (the queue may drop a task); the workers' side of the status
protocol (claim, progress, finish, re-queue) is ``workers.job_rows``.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable

import sqlalchemy as sa
from pydantic import BaseModel
from sqlalchemy.orm import Session

from contracts.jobs import TrainPayload
from contracts.queue import enqueue_job
from spherelabel.errors import ConfigError
from spherelabel.stacks import needed_groups, resolve, resolve_all

from ..db import Job, JobStatus, JobType, Project, Role, Scan, User, utcnow
from ..db.session import begin_write, rows_affected
from ..errors import Conflict, Invalid, NotFound
from ..schemas.jobs import JobCreate
from ..settings import Settings
from . import members as members_service

SCAN_DELETED = "the scan was deleted"
log = logging.getLogger(__name__)


def new_job(
    *,
    type: JobType,
    payload: BaseModel,
    user: User | None,
    project_id: int | None = None,
    scan_id: int | None = None,
) -> Job:
    """A queued job row (not yet added: the caller adds it inside its own transaction).

    A payload with ``parent_job_id`` (an ensemble member's) sets ``parent_id``.
    """
    return Job(
        type=type,
        status=JobStatus.queued,
        payload=payload.model_dump(mode="json"),
        project_id=project_id,
        scan_id=scan_id,
        parent_id=getattr(payload, "parent_job_id", None),
        created_by_id=None if user is None else user.id,
    )


def enqueue(settings: Settings | None, job_ids: Iterable[int]) -> None:
    """Put committed job rows on the queue. Never fails the request: if the queue is down the
    rows stay queued and the next sweep of any worker enqueues them."""
    if settings is None:
        return
    for job_id in job_ids:
        try:
            enqueue_job(settings.huey_url, job_id)
        except Exception:  # any queue failure: the row is the source of truth
            log.warning("could not enqueue job %s; the workers' sweep will", job_id, exc_info=True)


def check_stack(project: Project, stack: str) -> None:
    """Invalid (422) unless ``stack`` is a stack name whose groups the project's scans have."""
    try:
        wanted = resolve(stack)
        held = set(needed_groups(resolve_all(list(project.maps.get("stacks", [])))))
    except ConfigError as exc:
        raise Invalid(str(exc), code="unknown_stack") from None
    missing = [g for g in wanted.groups if g not in held]
    if missing:
        raise Invalid(
            f"the scans of project {project.id} have no {', '.join(missing)} maps for stack "
            f"{wanted.name}; they have {', '.join(sorted(held)) or 'none'}",
            code="stack_not_in_project",
        )


def _check_refs(session: Session, body: JobCreate) -> tuple[int | None, int | None]:
    """Everything the payload names exists and fits: 404/409/422 now, not a failed job later."""
    payload = body.payload
    project_id = getattr(payload, "project_id", None)
    scan_ids = list(getattr(payload, "scan_ids", []))
    scan_id = getattr(payload, "scan_id", None)
    project = None if project_id is None else session.get(Project, project_id)
    if project_id is not None and project is None:
        raise NotFound(f"project {project_id} does not exist")
    if isinstance(payload, TrainPayload) and project is not None and payload.options.stack:
        check_stack(project, payload.options.stack)
    wanted = scan_ids + ([scan_id] if scan_id is not None else [])
    if wanted:
        found = dict(
            session.execute(sa.select(Scan.id, Scan.project_id).where(Scan.id.in_(wanted))).all()
        )
        missing = sorted(set(wanted) - set(found))
        if missing:
            raise NotFound(f"scan(s) {missing[:20]} do not exist")
        if project_id is not None and any(found[s] != project_id for s in wanted):
            raise Conflict(f"every scan must belong to project {project_id}")
        if project_id is None:
            project_id = found[wanted[0]]
    return project_id, scan_id


def _check_access(session: Session, body: JobCreate, user: User) -> None:
    payload = body.payload
    project_id = getattr(payload, "project_id", None)
    if project_id is not None:
        members_service.require(session, user=user, project_id=project_id, role=Role.curator)
    scan_ids = list(getattr(payload, "scan_ids", []))
    scan_id = getattr(payload, "scan_id", None)
    wanted = scan_ids + ([scan_id] if scan_id is not None else [])
    members_service.require_scans(session, user=user, scan_ids=wanted, role=Role.curator)


def submit_job(
    session: Session, *, body: JobCreate, user: User, settings: Settings | None = None
) -> Job:
    """Insert a queued job and (with ``settings``) enqueue it; ``user`` must curate the
    project(s) it names (non-members: as if they did not exist)."""
    begin_write(session)  # the checks' reads and the insert: one write transaction
    _check_access(session, body, user)
    project_id, scan_id = _check_refs(session, body)
    job = new_job(
        type=JobType(body.type),
        payload=body.payload,
        user=user,
        project_id=project_id,
        scan_id=scan_id,
    )
    session.add(job)
    session.commit()
    enqueue(settings, [job.id])
    return job


def get_job(session: Session, *, job_id: int) -> Job:
    job = session.get(Job, job_id)
    if job is None:
        raise NotFound(f"job {job_id} does not exist")
    return job


def job_file(session: Session, *, job_id: int, name: str) -> tuple[str, int]:
    """(blob SHA-256, bytes) of file ``name`` that export job ``job_id`` wrote (its
    ``result["files"]``); NotFound for another job type, an unfinished job or an unknown name."""
    job = get_job(session, job_id=job_id)
    if job.type is not JobType.export:
        raise NotFound(f"job {job_id} is a {job.type.value} job: only export jobs have files")
    files = job.result.get("files") if isinstance(job.result, dict) else None
    for entry in files or []:
        if isinstance(entry, dict) and entry.get("name") == name:
            return str(entry["sha256"]), int(entry.get("bytes", 0))
    if job.status is not JobStatus.succeeded:
        raise NotFound(f"job {job_id} is {job.status.value}: it has no file {name!r} (yet)")
    raise NotFound(f"export job {job_id} has no file {name!r}", hint="GET /jobs/{id} lists them")


def list_jobs(
    session: Session,
    *,
    user: User,
    status: JobStatus | None = None,
    type: JobType | None = None,
    project_id: int | None = None,
    scan_id: int | None = None,
    parent_id: int | None = None,
    top_level: bool = False,
    limit: int = 100,
    offset: int = 0,
) -> list[Job]:
    """Jobs of ``user``'s projects, newest first (NotFound for a ``project_id`` they are not a
    member of); ``parent_id``: the member jobs of that train job; ``top_level``: no member
    jobs."""
    q = sa.select(Job).order_by(Job.id.desc()).limit(limit).offset(offset)
    if project_id is not None:
        members_service.require(session, user=user, project_id=project_id)
    visible = members_service.visible_project_ids(session, user=user)
    if visible is not None:
        q = q.where(Job.project_id.in_(visible))
    if status is not None:
        q = q.where(Job.status == status)
    if type is not None:
        q = q.where(Job.type == type)
    if project_id is not None:
        q = q.where(Job.project_id == project_id)
    if scan_id is not None:
        q = q.where(Job.scan_id == scan_id)
    if parent_id is not None:
        q = q.where(Job.parent_id == parent_id)
    if top_level:
        q = q.where(Job.parent_id.is_(None))
    return list(session.scalars(q))


def cancel_job(session: Session, *, job_id: int) -> Job:
    """A queued job is cancelled at once; a running one is asked to stop (the worker checks)."""
    begin_write(session)
    now = utcnow()
    queued = session.execute(
        sa.update(Job)
        .where(Job.id == job_id, Job.status == JobStatus.queued)
        .values(
            status=JobStatus.cancelled, cancel_requested=True, finished_at=now, message="cancelled"
        )
    )
    if rows_affected(queued) == 0:
        session.execute(
            sa.update(Job)
            .where(Job.id == job_id, Job.status == JobStatus.running)
            .values(cancel_requested=True)
        )
    session.commit()
    job = get_job(session, job_id=job_id)
    session.refresh(job)
    if job.status.finished and job.status is not JobStatus.cancelled:
        raise Conflict(f"job {job_id} has {job.status.value} already", status=job.status.value)
    return job


def fail_unfinished_for_scan(session: Session, *, scan_id: int) -> None:
    """Inside the caller's write transaction: fail the scan's queued and running jobs (before
    it is deleted; ``jobs.scan_id`` then becomes NULL and the history stays)."""
    session.execute(
        sa.update(Job)
        .where(Job.scan_id == scan_id, Job.status.in_([JobStatus.queued, JobStatus.running]))
        .values(
            status=JobStatus.failed,
            finished_at=utcnow(),
            error=SCAN_DELETED,
            message=SCAN_DELETED,
            cancel_requested=True,
        )
    )
