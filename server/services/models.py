"""Model versions: registered by training jobs, promoted to active (one per project), retired."""

from __future__ import annotations

from typing import Any

import sqlalchemy as sa
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from ..db import ModelStatus, ModelVersion, utcnow
from ..db.session import begin_write
from ..errors import Conflict, NotFound
from . import projects as projects_service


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
    begin_write(session)
    row = get_model(session, model_id=model_id)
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
    try:
        session.commit()
    except IntegrityError:  # a concurrent promotion won; the partial unique index refused ours
        session.rollback()
        raise Conflict("another version was promoted at the same time; retry") from None
    return row


def retire(session: Session, *, model_id: int) -> ModelVersion:
    begin_write(session)
    row = get_model(session, model_id=model_id)
    if row.status is not ModelStatus.retired:
        row.status, row.retired_at = ModelStatus.retired, utcnow()
        session.commit()
    return row
