"""The retrain policy: start a train job once enough new human labels have come in.

Counted since the newer of the active version's creation and the project's last train job (so a
retrain whose version stayed a candidate does not fire again on the same labels): scans whose
newest human label version was saved in that time and covers ``verified_coverage`` of the scan,
and pixels changed by annotation events in that time. At most one train job per project is
unfinished at a time. The check and the new job are one transaction holding the project row, so
several workers sweeping at once start one retrain, not several.
"""

from __future__ import annotations

from datetime import datetime

import sqlalchemy as sa
from sqlalchemy.orm import Session

from contracts.jobs import TrainPayload
from server.db import AnnotationEvent, Job, JobStatus, JobType, Project, Scan
from server.db.session import begin_write
from server.services import jobs as jobs_service
from server.services.human_labels import human_coverage, human_version

from .config import RetrainPolicy
from .ensemble import active_version

_FINISHED = (JobStatus.succeeded, JobStatus.failed, JobStatus.cancelled)


def _train_parents(session: Session, project_id: int) -> list[Job]:
    rows = session.scalars(
        sa.select(Job)
        .where(Job.project_id == project_id, Job.type == JobType.train)
        .order_by(Job.id.desc())
        .limit(100)
    )
    return [j for j in rows if "parent_job_id" not in j.payload]


def since(session: Session, project_id: int) -> datetime | None:
    """Start of the counting window (None: the project never trained)."""
    marks = [j.created_at for j in _train_parents(session, project_id)[:1]]
    active = active_version(session, project_id)
    if active is not None:
        marks.append(active.created_at)
    return max(marks) if marks else None


def progress_since(
    session: Session, project_id: int, start: datetime | None, coverage: float
) -> tuple[int, int]:
    """(newly verified scans, corrected pixels) of the project since ``start``."""
    scans = list(session.scalars(sa.select(Scan).where(Scan.project_id == project_id)))
    verified = 0
    for scan in scans:
        row = human_version(session, scan.id)
        fresh = row is not None and (start is None or row.created_at > start)
        if fresh and human_coverage(scan, row) >= coverage:
            verified += 1
    q = sa.select(sa.func.coalesce(sa.func.sum(AnnotationEvent.pixels_changed), 0)).where(
        AnnotationEvent.scan_id.in_([s.id for s in scans])
    )
    if start is not None:
        q = q.where(AnnotationEvent.created_at > start)
    pixels = int(session.scalar(q) or 0)
    return verified, pixels


def due(session: Session, project_id: int, policy: RetrainPolicy) -> str | None:
    """Why a retrain is due now, or None."""
    if not policy.enabled:
        return None
    if any(j.status not in _FINISHED for j in _train_parents(session, project_id)):
        return None
    verified, pixels = progress_since(
        session, project_id, since(session, project_id), policy.verified_coverage
    )
    if policy.verified_scans is not None and verified >= policy.verified_scans:
        return f"{verified} newly verified scan(s) (policy: {policy.verified_scans})"
    if policy.corrected_pixels is not None and pixels >= policy.corrected_pixels:
        return f"{pixels} corrected pixel(s) (policy: {policy.corrected_pixels})"
    return None


def maybe_retrain(session: Session, project_id: int, policy: RetrainPolicy) -> Job | None:
    """A new queued train job if the policy says so (holding the project row), else None."""
    begin_write(session)
    project = session.scalar(sa.select(Project).where(Project.id == project_id).with_for_update())
    reason = None if project is None else due(session, project_id, policy)
    if reason is None:
        session.commit()
        return None
    job = jobs_service.new_job(
        type=JobType.train,
        payload=TrainPayload(
            project_id=project_id,
            members=len(policy.members),
            epochs=policy.epochs,
            options={"member_names": list(policy.members)},
        ),
        user=None,
        project_id=project_id,
    )
    job.message = f"retrain policy: {reason}"
    session.add(job)
    session.commit()
    return job


def project_ids(session: Session) -> list[int]:
    return list(session.scalars(sa.select(Project.id).order_by(Project.id)))
