"""Refine, export and evaluate jobs on the stored scans."""

from __future__ import annotations

import sqlalchemy as sa

from contracts.jobs import EvaluatePayload, ExportPayload, RefinePayload
from server.db import Job, JobStatus, JobType, LabelSource, LabelVersion, ModelVersion, Scan

from .conftest import Env
from .test_training import train


def test_refine_adds_one_refined_label_version(env: Env) -> None:
    scan = env.scans()[1]
    payload = RefinePayload(scan_id=scan.id, method="knn")
    job_id = env.submit(JobType.refine, payload, scan_id=scan.id)
    env.drain()
    job = env.job(job_id)
    assert job.status is JobStatus.succeeded, job.error
    assert job.result["from_version"] == 2 and job.result["label_version"] == 3
    with env.ctx.db.session_factory() as session:
        session.execute(sa.update(Job).where(Job.id == job_id).values(status=JobStatus.queued))
        session.commit()
    env.ctx.enqueue(job_id)  # run again: the version it made is found, not made twice
    env.drain()
    assert env.job(job_id).result["reused"]
    with env.ctx.db.session_factory() as session:
        rows = list(
            session.scalars(
                sa.select(LabelVersion).where(
                    LabelVersion.scan_id == scan.id, LabelVersion.source == LabelSource.refined
                )
            )
        )
    assert [r.version for r in rows] == [3]


def test_export_stores_the_labelled_cloud_and_masks(env: Env) -> None:
    scan = env.scans()[0]
    job_id = env.submit(JobType.export, ExportPayload(scan_ids=[scan.id], format="ply"))
    env.drain()
    job = env.job(job_id)
    assert job.status is JobStatus.succeeded, job.error
    names = {f["name"] for f in job.result["files"]}
    assert {"scan0.ply", "scan0_refined.png", "scan0_diff.png", "scan0_stage3.json"} <= names
    assert all(env.ctx.storage.exists(f["sha256"]) for f in job.result["files"])


def test_evaluate_scores_the_active_version(env: Env) -> None:
    train(env, epochs=1, refresh=False)
    env.drain()
    job_id = env.submit(JobType.evaluate, EvaluatePayload(project_id=env.project_id))
    env.drain()
    job = env.job(job_id)
    assert job.status is JobStatus.succeeded, job.error
    assert 0 <= job.result["miou_no_void"] <= 1 and len(job.result["scans"]) == 3
    with env.ctx.db.session_factory() as session:
        (version,) = session.scalars(
            sa.select(ModelVersion).where(ModelVersion.project_id == env.project_id)
        )
        assert version.metrics["evaluation"]["job_id"] == job_id


def test_refine_reuses_the_stored_stage1_features(env: Env) -> None:
    from spherelabel.features import FeatureParams, compute_features
    from workers.pointclouds import read_points, stage1_features

    scan = env.scans()[0]
    with env.ctx.db.session_factory() as session:
        stored = stage1_features(env.ctx.storage, session, scan.id)
        row = session.get(Scan, scan.id)
        assert row is not None
        points, _ = read_points(env.ctx.storage, row, dict(row.project.grid))
    assert stored is not None and len(stored.valid) == len(points)
    fresh = compute_features(points.scanner_xyz(), FeatureParams(**row.project.features))
    assert (stored.valid == fresh.valid).all()
    assert abs(stored.eigenvalues[stored.valid] - fresh.eigenvalues[fresh.valid]).max() < 1e-5


def test_stage3_uses_the_stored_projection(env: Env) -> None:
    """Refine and export take the maps ingest stored (the ones the labels were painted on); with
    the resolved pose, projecting the points again gives the same maps."""
    from server.services import artefacts as artefacts_service
    from spherelabel.projected import PIXEL, WINNER
    from workers.pointclouds import read_points

    scan = env.scans()[0]
    with env.ctx.db.session_factory() as session:
        row = session.get(Scan, scan.id)
        assert row is not None
        blobs = artefacts_service.scan_blobs(session, scan_id=scan.id)
        _, stored = read_points(env.ctx.storage, row, dict(row.project.grid), blobs)
        _, fresh = read_points(env.ctx.storage, row, dict(row.project.grid))
    assert (stored.pixel == env.ctx.storage.load_array(blobs[PIXEL])).all()
    assert (stored.winner == env.ctx.storage.load_array(blobs[WINNER])).all()
    assert (fresh.pixel == stored.pixel).all() and (fresh.winner == stored.winner).all()
