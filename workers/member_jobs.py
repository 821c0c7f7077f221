"""A train job and its member jobs: the links between the rows and the lock the parent is
settled under. ``training`` (plan, members, settle) and ``versions`` (the join) both use these,
so neither imports the other's internals."""

from __future__ import annotations

import sqlalchemy as sa
from pydantic import ValidationError
from sqlalchemy.orm import Session

from contracts.train import TrainPlan
from server.db import Job, JobType
from server.db.session import begin_write

from .jobrun import JobFailed


def is_member(job: Job) -> bool:
    return job.type is JobType.train and "parent_job_id" in job.payload


def child_ids(parent: Job) -> list[int]:
    return [int(m["job_id"]) for m in parent.result.get("members", [])]


def stored_plan(parent: Job) -> TrainPlan:
    """The plan the parent wrote (JobFailed when it is missing or unreadable)."""
    if "plan" not in parent.result:
        raise JobFailed(f"train job {parent.id} has no plan")
    try:
        return TrainPlan.model_validate(parent.result["plan"])
    except ValidationError as exc:
        raise JobFailed(f"the plan of train job {parent.id}: {exc.errors()[0]['msg']}") from None


def lock_job(session: Session, job_id: int) -> Job | None:
    """Start a write transaction holding job ``job_id``'s row (FOR UPDATE; SQLite: IMMEDIATE)."""
    begin_write(session)
    job = session.scalar(sa.select(Job).where(Job.id == job_id).with_for_update())
    if job is not None:
        session.refresh(job)
    return job
