"""The retrain loop through the queue: members as child jobs, one version, promotion, refresh;
warm starts from the active version (an imported one too) where its members fit."""

from __future__ import annotations

from contextlib import ExitStack
from pathlib import Path

import sqlalchemy as sa

from contracts.jobs import TrainPayload
from models.checkpoint import read_checkpoint
from server.db import (
    Job,
    JobStatus,
    JobType,
    ModelStatus,
    ModelVersion,
    Prediction,
    ReviewItem,
    ReviewStatus,
    Scan,
)
from server.services import model_import
from server.services import models as models_service
from server.services.model_import import Upload
from tests.conftest import member_checkpoint
from workers.ensemble import load_members, score
from workers.member_jobs import child_ids
from workers.samples import labelled_sample

from .conftest import TINY, Env


def train(env: Env, epochs: int = 2, **options: object) -> int:
    payload = TrainPayload(
        project_id=env.project_id, epochs=epochs, options={**TINY, "patience": 5, **options}
    )
    return env.submit(JobType.train, payload)


def versions(env: Env) -> list[ModelVersion]:
    with env.ctx.db.session_factory() as session:
        q = sa.select(ModelVersion).where(ModelVersion.project_id == env.project_id)
        return list(session.scalars(q.order_by(ModelVersion.version)))


def test_train_registers_promotes_and_refreshes_predictions(env: Env) -> None:
    job_id = train(env)
    env.drain()
    job = env.job(job_id)
    assert job.status is JobStatus.succeeded, (job.message, job.error)
    assert job.progress == 1.0 and "plan:" in job.log and job.attempts == 1
    members = [env.job(i) for i in child_ids(job)]
    assert len(members) == 2
    for m in members:
        assert m.status is JobStatus.succeeded and m.type is JobType.train
        assert "epoch 1" in m.log and m.result["weights_sha256"]
        assert env.ctx.storage.exists(m.result["weights_sha256"])
    assert members[0].result["seed"] != members[1].result["seed"]
    (version,) = versions(env)
    assert version.status is ModelStatus.active and version.job_id == job_id
    assert job.result["promoted"] and job.result["model_version_id"] == version.id
    assert "no version was active" in job.result["decision"]
    assert [m["weights_sha256"] for m in version.members] == [
        m.result["weights_sha256"] for m in members
    ]
    assert version.metrics["val_scans"] == 1 and version.metrics["val_miou"] is not None
    # the join scored the new ensemble from the members' stored validation probabilities;
    # running the ensemble on the validation scan gives the same score
    assert all(env.ctx.storage.exists(m.result["val_probs_sha256"]) for m in members)
    with env.ctx.db.session_factory() as session:
        val = [
            labelled_sample(
                session,
                env.ctx.storage,
                session.get_one(Scan, e["scan_id"]),
                label_version=e["label_version"],
            )
            for e in job.result["plan"]["val"]
        ]
    direct = score(load_members(env.ctx.storage, version, "cpu"), val, "cpu")
    assert abs(direct["miou_no_void"] - version.metrics["val_miou"]) < 1e-3

    # the refresh: one predict job (up to 5 scans each) over the scans not fully labelled (2 of 3)
    predict = env.job(job.result["predict_job_id"])
    assert predict.type is JobType.predict and predict.status is JobStatus.succeeded
    scans = {s.name: s.id for s in env.scans()}
    assert sorted(predict.payload["scan_ids"]) == sorted([scans["scan1"], scans["scan2"]])
    with env.ctx.db.session_factory() as session:
        preds = list(
            session.scalars(sa.select(Prediction).where(Prediction.model_version_id == version.id))
        )
        items = list(
            session.scalars(sa.select(ReviewItem).where(ReviewItem.project_id == env.project_id))
        )
    assert {p.scan_id for p in preds} == {scans["scan1"], scans["scan2"]}
    assert predict.result["review_items"] == len(items)
    assert all(i.status is ReviewStatus.open and i.model_version_id == version.id for i in items)


def test_running_a_training_twice_creates_one_version(env: Env) -> None:
    job_id = train(env, epochs=1, refresh=False)
    env.drain()
    assert env.job(job_id).status is JobStatus.succeeded
    # a duplicate delivery of a finished job is a no-op ...
    env.ctx.enqueue(job_id)
    env.drain()
    # ... and a job run again from queued (the reaper after a lost join) reuses plan and members
    with env.ctx.db.session_factory() as session:
        session.execute(sa.update(Job).where(Job.id == job_id).values(status=JobStatus.queued))
        session.commit()
    env.ctx.enqueue(job_id)
    env.drain()
    job = env.job(job_id)
    assert job.status is JobStatus.succeeded and job.attempts == 2
    assert len(versions(env)) == 1
    with env.ctx.db.session_factory() as session:
        n = session.scalar(
            sa.select(sa.func.count())
            .select_from(Job)
            .where(Job.project_id == env.project_id, Job.type == JobType.train)
        )
    assert n == 3  # the parent and its two members, not four


def test_a_version_that_may_not_be_promoted_stays_a_candidate(env: Env) -> None:
    first = train(env, epochs=1, refresh=False)
    env.drain()
    second = train(env, epochs=1, promote="never")
    env.drain()
    v1, v2 = versions(env)
    assert v1.status is ModelStatus.active and v2.status is ModelStatus.candidate
    job = env.job(second)
    assert job.status is JobStatus.succeeded and not job.result["promoted"]
    assert job.result["predict_job_id"] is None and "candidate" in job.result["decision"]
    # the second training warm-started every member from the active version
    plan = job.result["plan"]
    assert plan["base_model_version_id"] == v1.id
    assert [m["init_sha256"] for m in plan["members"]] == [m["weights_sha256"] for m in v1.members]
    assert env.job(first).result["plan"]["base_model_version_id"] is None


def test_time_budget_option_ends_each_member_after_the_epoch_that_spends_it(env: Env) -> None:
    job_id = train(env, epochs=4, time_budget_s=1e-3, refresh=False)
    env.drain()
    job = env.job(job_id)
    assert job.status is JobStatus.succeeded, (job.message, job.error)
    assert [env.job(i).result["epochs_run"] for i in child_ids(job)] == [1, 1]


def import_and_promote(env: Env, tmp_path: Path) -> ModelVersion:
    """Two float16 unet_tiny members imported through the import service, promoted with the
    refresh (what ``POST /projects/{id}/models`` then ``POST /models/{id}/promote`` do)."""
    paths = [member_checkpoint(tmp_path / f"{i}_unet_tiny.pt", half=True) for i in range(2)]
    with env.ctx.db.session_factory() as session, ExitStack() as files:
        uploads = [Upload(p.name, files.enter_context(p.open("rb"))) for p in paths]
        version = model_import.import_model_version(
            session, env.ctx.storage, project_id=env.project_id, uploads=uploads
        )
        row, job_ids = models_service.promote_and_refresh(
            session, model_id=version.id, user_id=env.user_id
        )
        session.expunge(row)
    for job_id in job_ids:
        env.ctx.enqueue(job_id)
    return row


def test_a_retrain_fine_tunes_an_imported_version(env: Env, tmp_path: Path) -> None:
    imported = import_and_promote(env, tmp_path)
    env.drain()  # the promotion's refresh: predictions of the two scans not fully labelled
    with env.ctx.db.session_factory() as session:
        preds = session.scalars(
            sa.select(Prediction.scan_id).where(Prediction.model_version_id == imported.id)
        ).all()
    assert len(preds) == 2
    job_id = train(env, epochs=1, refresh=False)
    env.drain()
    job = env.job(job_id)
    assert job.status is JobStatus.succeeded, (job.message, job.error)
    plan = job.result["plan"]
    assert plan["base_model_version_id"] == imported.id
    assert [m["init_sha256"] for m in plan["members"]] == [
        m["weights_sha256"] for m in imported.members
    ]
    for child in (env.job(i) for i in child_ids(job)):
        assert child.result["warm_start"] and "warm start" in child.log
        tuned = read_checkpoint(env.ctx.storage.path(child.result["weights_sha256"]))[1]
        # the imported normalisation is kept (a member from scratch fits it to the scans)
        assert tuned.encoder_init.startswith("warm start") and tuned.inputs.mean == [0.0] * 3
    (_, v2) = versions(env)
    assert v2.status is ModelStatus.active


def test_a_base_member_of_another_fusion_is_not_a_warm_start(env: Env) -> None:
    train(env, epochs=1, refresh=False, stack="IRZ_N3", fusion="early")
    env.drain()
    second = train(env, epochs=1, refresh=False, stack="IRZ_N3")  # multi-encoder fusion
    env.drain()
    job = env.job(second)
    assert job.status is JobStatus.succeeded, (job.message, job.error)
    v1, _ = versions(env)
    assert job.result["plan"]["base_model_version_id"] == v1.id
    assert [m["init_sha256"] for m in job.result["plan"]["members"]] == [None, None]
    assert not any(env.job(i).result["warm_start"] for i in child_ids(job))
