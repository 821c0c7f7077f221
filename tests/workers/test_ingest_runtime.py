"""Ingest on the common job runtime: its progress, a cancel, bad input, a crash, a deleted scan."""

from __future__ import annotations

import json

import sqlalchemy as sa

from contracts.jobs import FeaturesPayload, IngestPayload
from server.db import Artefact, Job, JobStatus, JobType, Project, Scan, ScanStatus
from server.services import jobs as jobs_service
from workers.ingest import ingest_body
from workers.jobrun import JobRun, Outcome, execute

from .conftest import Env


class RecordingRun(JobRun):
    """A run that also keeps every progress report the body made (fraction, message)."""

    seen: list[tuple[float, str]]

    def progress(self, fraction: float, message: str) -> None:
        self.seen.append((fraction, message))
        super().progress(fraction, message)


def reingest(env: Env, scan: Scan) -> int:
    """A queued ingest job of one of the project's (ready) scans; its id."""
    return env.submit(JobType.ingest, IngestPayload(scan_id=scan.id), scan_id=scan.id)


def scan_row(env: Env, scan_id: int) -> Scan:
    with env.ctx.db.session_factory() as session:
        return session.get_one(Scan, scan_id)


def test_an_ingest_reports_its_stages_and_ends_ready(env: Env) -> None:
    scan = env.scans()[0]
    job_id = reingest(env, scan)
    run = RecordingRun(env.ctx, job_id)
    run.seen = []
    assert run.claim()
    execute(run, ingest_body)
    job = env.job(job_id)
    assert job.status is JobStatus.succeeded and job.message == "ready", job.error
    assert job.progress == 1.0 and job.worker == env.ctx.name and job.attempts == 1
    assert job.result["shape"] == [scan.height, scan.width]
    assert job.result["artefacts"] > 0 and job.result["predict_job_id"] is None
    assert job.result["label_version"] is None  # the scan had labels: nothing imported again
    stages = [m for _, m in run.seen]
    for stage in ["reading", "scanner pose", "projecting", "storing artefacts", "saving"]:
        assert stage in stages, stages
    assert stages.index("reading") < stages.index("projecting") < stages.index("saving")
    fractions = [f for f, _ in run.seen]
    assert fractions == sorted(fractions) and fractions[-1] == 0.97
    assert scan_row(env, scan.id).status is ScanStatus.ready
    assert not run.claim()  # finished: a second delivery claims nothing


def test_a_features_job_recomputes_with_its_overrides(env: Env) -> None:
    scan = env.scans()[1]
    payload = FeaturesPayload(scan_id=scan.id, features={"radius": 0.3})
    job_id = env.submit(JobType.features, payload, scan_id=scan.id)
    env.drain()
    job = env.job(job_id)
    assert job.status is JobStatus.succeeded and job.message == "ready", job.error
    with env.ctx.db.session_factory() as session:
        sha = session.scalar(
            sa.select(Artefact.sha256).where(
                Artefact.scan_id == scan.id,
                Artefact.prediction_id.is_(None),
                Artefact.name == "manifest.json",
            )
        )
    assert sha is not None
    manifest = json.loads(env.ctx.storage.read_bytes(sha))
    assert manifest["features"]["radius"] == 0.3  # the project's is 0.5
    assert manifest["features"]["max_neighbors"] == 20  # the rest are the project's


def test_a_cancel_stops_the_ingest_and_fails_its_scan(env: Env) -> None:
    scan = env.scans()[1]
    job_id = reingest(env, scan)

    def cancelled_while_running(run: JobRun, job: Job) -> Outcome:
        with run.ctx.db.session_factory() as session:  # a user's cancel of the running job
            jobs_service.cancel_job(session, job_id=job.id)
        return ingest_body(run, job)

    run = JobRun(env.ctx, job_id)
    assert run.claim()
    execute(run, cancelled_while_running)
    job = env.job(job_id)
    assert job.status is JobStatus.cancelled and job.message == "cancelled"
    assert job.progress < 0.1  # stopped at its first report ("reading")
    assert "cancelled on request" in env.job(job_id).log
    row = scan_row(env, scan.id)
    assert row.status is ScanStatus.failed and row.error == "ingest cancelled"


def test_a_cancel_once_the_body_stores_is_too_late(env: Env) -> None:
    job_id = reingest(env, env.scans()[0])

    def stores_then_cancelled(run: JobRun, job: Job) -> Outcome:
        run.storing()
        with run.ctx.db.session_factory() as session:
            jobs_service.cancel_job(session, job_id=job.id)
        run.beat()  # the heartbeat sees the request
        assert run.cancelled.is_set()
        run.check()
        return Outcome(result={"stored": True}, message="stored")

    run = JobRun(env.ctx, job_id)
    assert run.claim()
    execute(run, stores_then_cancelled)
    job = env.job(job_id)
    assert job.status is JobStatus.succeeded and job.result == {"stored": True}


def test_a_bad_grid_fails_the_job_and_the_scan_with_the_traceback(env: Env) -> None:
    scan = env.scans()[2]
    with env.ctx.db.session_factory() as session:  # a grid no GridParams accepts
        session.execute(
            sa.update(Project)
            .where(Project.id == env.project_id)
            .values(grid={"step_v_deg": -1.0, "step_h_deg": 1.0})
        )
        session.commit()
    job_id = reingest(env, scan)
    env.drain()
    job = env.job(job_id)
    assert job.status is JobStatus.failed
    assert job.message.startswith("ValidationError: ") and "step_v_deg" in job.message
    assert job.error is not None and job.error.startswith("Traceback")
    row = scan_row(env, scan.id)
    assert row.status is ScanStatus.failed and (row.error or "").startswith("Traceback")
    assert "ValidationError" in (row.error or "")


def test_a_file_that_does_not_read_fails_with_its_uploaded_name(env: Env) -> None:
    scan = env.scans()[0]
    sha = env.ctx.storage.put_bytes(b"1 2 3\n1 2 oops\n").sha256
    with env.ctx.db.session_factory() as session:
        session.execute(
            sa.update(Scan)
            .where(Scan.id == scan.id)
            .values(source_sha256=sha, source_name="broken.xyz", source_format="xyz")
        )
        session.commit()
    job_id = reingest(env, scan)
    env.drain()
    job = env.job(job_id)
    assert job.status is JobStatus.failed and job.message.startswith("broken.xyz: "), job.message
    assert job.error == job.message and f"failed: {job.message}" in job.log
    row = scan_row(env, scan.id)
    assert row.status is ScanStatus.failed and row.error == job.message


def test_an_ingest_of_a_deleted_scan_fails(env: Env) -> None:
    job_id = env.submit(JobType.ingest, IngestPayload(scan_id=2**31 - 1))
    env.drain()
    job = env.job(job_id)
    assert job.status is JobStatus.failed and job.message == "the scan was deleted"
    assert job.error == "the scan was deleted"
