"""The queue on Huey (SQLite file, Redis) and the reaper, without training anything."""

from __future__ import annotations

from datetime import timedelta

import pytest
import sqlalchemy as sa

from contracts.jobs import EvaluatePayload, IngestPayload
from contracts.queue import build_huey, enqueue_job, parse_queue_url, queued_job_ids
from server.db import Job, JobStatus, JobType, Scan, ScanStatus, utcnow
from spherelabel.errors import ConfigError
from workers.context import WorkerContext
from workers.dispatch import TASKS
from workers.sweep import sweep

from .conftest import Env, fast_config


def test_queue_urls() -> None:
    assert parse_queue_url("sqlite:////data/queue.db") == (
        "sqlite",
        "/data/queue.db",
        "spherelabel",
    )
    assert parse_queue_url("sqlite:///queue.db?queue=b") == ("sqlite", "queue.db", "b")
    assert parse_queue_url("redis://h:6379/2?queue=x_1") == ("redis", "redis://h:6379/2", "x_1")
    for bad in ("amqp://h/", "sqlite://", "redis://h?queue=a%20b"):
        with pytest.raises(ConfigError):
            parse_queue_url(bad)


def test_every_job_type_has_a_task() -> None:
    assert set(TASKS) == set(JobType)


def _evaluate_job(env: Env) -> int:
    with env.ctx.db.session_factory() as session:
        job = Job(
            type=JobType.evaluate,
            status=JobStatus.queued,
            payload=EvaluatePayload(project_id=env.project_id).model_dump(),
            project_id=env.project_id,
        )
        session.add(job)
        session.commit()
        return job.id


def test_enqueue_job_reaches_the_workers_queue(env: Env) -> None:
    job_id = _evaluate_job(env)
    enqueue_job(env.ctx.settings.huey_url, job_id)  # what the API calls after committing the row
    assert queued_job_ids(env.huey) == {job_id}
    env.drain()
    job = env.job(job_id)  # no model yet: a clean failure with the reason
    assert job.status is JobStatus.failed and "no active model version" in job.message
    assert job.attempts == 1 and job.worker and "failed" in job.log
    assert queued_job_ids(env.huey) == set()


def test_sweep_enqueues_queued_jobs_the_queue_lost_once(env: Env) -> None:
    job_id = _evaluate_job(env)  # committed, never enqueued (or its task was lost)
    huey = build_huey(env.ctx.settings.huey_url)
    assert job_id in sweep(env.ctx, huey).enqueued
    assert job_id not in sweep(env.ctx, huey).enqueued  # it is in the queue now
    assert queued_job_ids(env.huey) >= {job_id}
    env.drain()
    assert env.job(job_id).status is JobStatus.failed


def _running(
    env: Env,
    type: JobType,
    *,
    age_s: float,
    attempts: int,
    scan_id: int | None = None,
    payload: dict[str, object] | None = None,
) -> int:
    with env.ctx.db.session_factory() as session:
        beat = utcnow() - timedelta(seconds=age_s)
        job = Job(
            type=type,
            status=JobStatus.running,
            payload=payload or {"project_id": env.project_id},
            project_id=env.project_id,
            scan_id=scan_id,
            worker="elsewhere:1",
            attempts=attempts,
            started_at=beat,
            heartbeat_at=beat,
        )
        session.add(job)
        session.commit()
        return job.id


def test_reaper_requeues_a_stale_job_then_gives_up(env: Env) -> None:
    ctx = WorkerContext(env.ctx.settings, fast_config(max_attempts=2, stale_after_s=5.0))
    huey = build_huey(env.ctx.settings.huey_url)
    fresh = _running(env, JobType.evaluate, age_s=1, attempts=1)
    stale = _running(env, JobType.evaluate, age_s=30, attempts=1)
    spent = _running(env, JobType.evaluate, age_s=30, attempts=2)
    ours = {fresh, stale, spent}  # the database is shared with other tests
    report = sweep(ctx, huey)
    assert ours & set(report.requeued) == {stale} and ours & set(report.failed) == {spent}
    assert env.job(fresh).status is JobStatus.running
    job = env.job(stale)
    assert job.status is JobStatus.queued and job.worker is None
    assert "elsewhere:1 stopped heartbeating" in job.message and "attempt 2 of 2" in job.message
    assert stale in queued_job_ids(huey)
    job = env.job(spent)
    assert job.status is JobStatus.failed and "given up" in (job.error or "")
    assert not ours & set(sweep(ctx, huey).requeued)  # nothing left to do
    ctx.close()


def test_reaper_fails_a_lost_ingest_with_its_scan(env: Env) -> None:
    ctx = WorkerContext(env.ctx.settings, fast_config(max_attempts=1, stale_after_s=5.0))
    scan = env.scans()[0]
    with env.ctx.db.session_factory() as session:
        session.execute(
            sa.update(Scan).where(Scan.id == scan.id).values(status=ScanStatus.processing)
        )
        session.commit()
    job_id = _running(
        env,
        JobType.ingest,
        age_s=30,
        attempts=1,
        scan_id=scan.id,
        payload=IngestPayload(scan_id=scan.id).model_dump(),
    )
    assert job_id in sweep(ctx, build_huey(env.ctx.settings.huey_url)).failed
    with env.ctx.db.session_factory() as session:
        row = session.get(Scan, scan.id)
        assert row is not None and row.status is ScanStatus.failed
        assert "stopped heartbeating" in (row.error or "")
    ctx.close()
