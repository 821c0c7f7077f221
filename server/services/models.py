"""Model versions: registered by training jobs (or imported), promoted to active (one per
project), retired.

A promotion refreshes the predictions (``refresh_jobs``): the ready scans people have not fully
labelled get predict jobs of the new active version, ``PREDICT_CHUNK`` scans each so that worker
slots share them; each predict job replaces the scan's prediction and its review items. A
training's join (``workers.versions``) and a promotion through the API (``promote_and_refresh``)
queue the same jobs.
"""

from __future__ import annotations

from typing import Any

import sqlalchemy as sa
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from contracts.jobs import PredictPayload

from ..db import Job, JobType, ModelStatus, ModelVersion, Scan, ScanStatus, utcnow
from ..db.session import begin_write
from ..errors import Conflict, NotFound
from . import jobs as jobs_service
from . import projects as projects_service
from .human_labels import human_coverage, human_version

FULLY_LABELLED = 0.999
"""A scan whose human labels cover this share of its pixels with a point needs no prediction."""
PREDICT_CHUNK = 5
"""Scans per refresh predict job: 10 scans make two jobs, which two worker slots run at once."""


def register_model_version(
    session: Session,
    *,
    project_id: int,
    members: list[dict[str, Any]],
    metrics: dict[str, Any] | None = None,
    recipe: dict[str, Any] | None = None,
    name: str = "",
    job_id: int | None = None,
) -> ModelVersion:
    """A new candidate version numbered after the project's newest (workers call this).

    Idempotent per ``job_id``: if that job registered a version already (a retried join), that
    version is returned and nothing is added; the partial unique index on ``job_id`` settles a
    race between two registrations of one job.
    """
    projects_service.get_project(session, project_id=project_id)
    for _ in range(5):  # two trainings finishing at once race for the number: retry
        begin_write(session)
        existing = _of_job(session, job_id)
        if existing is not None:
            session.commit()
            return existing
        newest = session.scalar(
            sa.select(sa.func.max(ModelVersion.version)).where(
                ModelVersion.project_id == project_id
            )
        )
        row = ModelVersion(
            project_id=project_id,
            version=(newest or 0) + 1,
            name=name,
            status=ModelStatus.candidate,
            members=members,
            metrics=metrics or {},
            recipe=recipe or {},
            job_id=job_id,
        )
        session.add(row)
        try:
            session.commit()
            return row
        except IntegrityError:  # the number was taken, or this job registered meanwhile
            session.rollback()
    raise Conflict(f"could not number a new model version of project {project_id}")


def _of_job(session: Session, job_id: int | None) -> ModelVersion | None:
    if job_id is None:
        return None
    return session.scalar(sa.select(ModelVersion).where(ModelVersion.job_id == job_id))


def get_model(session: Session, *, model_id: int) -> ModelVersion:
    row = session.get(ModelVersion, model_id)
    if row is None:
        raise NotFound(f"model version {model_id} does not exist")
    return row


def list_models(
    session: Session, *, project_id: int, status: ModelStatus | None = None
) -> list[ModelVersion]:
    projects_service.get_project(session, project_id=project_id)
    q = sa.select(ModelVersion).where(ModelVersion.project_id == project_id)
    if status is not None:
        q = q.where(ModelVersion.status == status)
    return list(session.scalars(q.order_by(ModelVersion.version.desc())))


def promote(session: Session, *, model_id: int) -> ModelVersion:
    """Make the version active; the previously active one is retired (in one transaction)."""
    row, _ = _promote(session, model_id, refresh=False, user_id=None)
    return row


def promote_and_refresh(
    session: Session, *, model_id: int, user_id: int | None
) -> tuple[ModelVersion, list[int]]:
    """``promote``, and in the same transaction the refresh's predict jobs (``refresh_jobs``,
    created by ``user_id``) unless the version was active already; (version, the queued jobs'
    ids for the caller to put on the queue)."""
    return _promote(session, model_id, refresh=True, user_id=user_id)


def _promote(
    session: Session, model_id: int, *, refresh: bool, user_id: int | None
) -> tuple[ModelVersion, list[int]]:
    begin_write(session)
    row = get_model(session, model_id=model_id)
    was_active = row.status is ModelStatus.active
    now = utcnow()
    session.execute(
        sa.update(ModelVersion)
        .where(
            ModelVersion.project_id == row.project_id,
            ModelVersion.status == ModelStatus.active,
            ModelVersion.id != row.id,
        )
        .values(status=ModelStatus.retired, retired_at=now)
    )
    session.flush()
    row.status, row.promoted_at, row.retired_at = ModelStatus.active, now, None
    jobs = []
    if refresh and not was_active:
        jobs = refresh_jobs(
            session, project_id=row.project_id, model_id=row.id, created_by_id=user_id
        )
    try:
        session.commit()
    except IntegrityError:  # a concurrent promotion won; the partial unique index refused ours
        session.rollback()
        raise Conflict("another version was promoted at the same time; retry") from None
    return row, [j.id for j in jobs]


def refresh_jobs(
    session: Session, *, project_id: int, model_id: int, created_by_id: int | None
) -> list[Job]:
    """Queued predict jobs of ``model_id`` for the project's ready scans that people have not
    fully labelled (``FULLY_LABELLED``), ``PREDICT_CHUNK`` scans each; added to the caller's
    transaction and flushed (ids set), not committed and not on the queue yet."""
    scans = list(
        session.scalars(
            sa.select(Scan)
            .where(Scan.project_id == project_id, Scan.status == ScanStatus.ready)
            .order_by(Scan.id)
        )
    )
    todo = [s.id for s in scans if human_coverage(s, human_version(session, s.id)) < FULLY_LABELLED]
    jobs = []
    for start in range(0, len(todo), PREDICT_CHUNK):
        job = jobs_service.new_job(
            type=JobType.predict,
            payload=PredictPayload(
                project_id=project_id,
                scan_ids=todo[start : start + PREDICT_CHUNK],
                model_version_id=model_id,
            ),
            user=None,
            project_id=project_id,
        )
        job.created_by_id = created_by_id
        jobs.append(job)
    session.add_all(jobs)
    session.flush()
    return jobs


def retire(session: Session, *, model_id: int) -> ModelVersion:
    begin_write(session)
    row = get_model(session, model_id=model_id)
    if row.status is not ModelStatus.retired:
        row.status, row.retired_at = ModelStatus.retired, utcnow()
        session.commit()
    return row
