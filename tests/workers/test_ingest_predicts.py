"""New scans arrive pre-labelled: ingesting into a project with an active model chains a predict."""

from __future__ import annotations

from pathlib import Path

import sqlalchemy as sa

from contracts.jobs import TrainPayload
from server.db import (
    JobStatus,
    JobType,
    ModelStatus,
    ModelVersion,
    Prediction,
    ReviewItem,
    Scan,
    ScanStatus,
    User,
)
from server.services import scans as scans_service
from spherelabel.io import write_scan
from spherelabel.synthetic import SynthParams, generate_scan

from .conftest import TINY, Env


def add_scan(env: Env, tmp_path: Path, name: str, seed: int) -> Scan:
    """A new synthetic scan uploaded into the project (queued ingest job, enqueued)."""
    params = SynthParams(step_v_deg=1.0, step_h_deg=1.0)
    path = write_scan(generate_scan("mangrove", seed, params), tmp_path / f"{name}.ply")
    with env.ctx.db.session_factory() as session:
        user = session.get_one(User, env.user_id)
        with env.ctx.storage.writing() as writer:
            writer.write(path.read_bytes())
            (scan,) = scans_service.register_file(
                session,
                env.ctx.storage,
                env.ctx.settings,
                project_id=env.project_id,
                writer=writer,
                filename=path.name,
                name=name,
                user=user,
                import_labels=False,
            )
        session.expunge(scan)
    return scan


def ingest_job(env: Env, scan_id: int) -> int:
    with env.ctx.db.session_factory() as session:
        job_id = scans_service.to_detail(session, session.get_one(Scan, scan_id)).ingest_job_id
    assert job_id is not None
    return job_id


def test_a_scan_added_after_a_promotion_is_predicted_when_its_ingest_ends(
    env: Env, tmp_path: Path
) -> None:
    train = env.submit(
        JobType.train,
        TrainPayload(project_id=env.project_id, epochs=1, options={**TINY, "refresh": False}),
    )
    env.drain()
    assert env.job(train).status is JobStatus.succeeded, env.job(train).error
    with env.ctx.db.session_factory() as session:
        active = session.scalar(
            sa.select(ModelVersion).where(
                ModelVersion.project_id == env.project_id,
                ModelVersion.status == ModelStatus.active,
            )
        )
    assert active is not None

    scan = add_scan(env, tmp_path, "late", seed=7)
    env.drain()
    ingest = env.job(ingest_job(env, scan.id))
    assert ingest.status is JobStatus.succeeded, ingest.error
    predict = env.job(ingest.result["predict_job_id"])
    assert predict.type is JobType.predict and predict.status is JobStatus.succeeded, predict.error
    assert predict.payload["scan_ids"] == [scan.id]
    assert predict.payload["model_version_id"] == active.id
    with env.ctx.db.session_factory() as session:
        row = session.get_one(Scan, scan.id)
        preds = list(session.scalars(sa.select(Prediction).where(Prediction.scan_id == scan.id)))
        items = session.scalar(
            sa.select(sa.func.count(ReviewItem.id)).where(ReviewItem.scan_id == scan.id)
        )
    assert row.status is ScanStatus.ready and row.head_version == 0  # nothing human yet
    assert [p.model_version_id for p in preds] == [active.id]
    assert row.mean_uncertainty is not None  # the overlays exist before anyone painted
    assert items == predict.result["review_items"]


def test_without_an_active_model_an_ingest_queues_no_predict(env: Env, tmp_path: Path) -> None:
    scan = add_scan(env, tmp_path, "early", seed=8)
    env.drain()
    ingest = env.job(ingest_job(env, scan.id))
    assert ingest.status is JobStatus.succeeded, ingest.error
    assert ingest.result["predict_job_id"] is None
    assert not env.unfinished()
