"""The retrain policy: off by default, one retrain when due, counting restarts after it."""

from __future__ import annotations

from server.db import AnnotationEvent, JobStatus
from workers.config import RetrainPolicy, WorkerConfig
from workers.policy import due, maybe_retrain

from .conftest import Env


def test_the_policy_is_off_by_default(env: Env) -> None:
    policy = WorkerConfig(_env_file=None).retrain
    assert not policy.enabled
    with env.ctx.db.session_factory() as session:
        assert due(session, env.project_id, policy) is None
        assert maybe_retrain(session, env.project_id, policy) is None


def test_verified_scans_start_one_retrain_at_a_time(env: Env) -> None:
    policy = RetrainPolicy(verified_scans=1, members=["unet_tiny"], epochs=1)
    with env.ctx.db.session_factory() as session:
        # scan0 is fully labelled by its imported ground truth; the other two are half done
        assert "1 newly verified scan" in str(due(session, env.project_id, policy))
        assert due(session, env.project_id, policy.model_copy(update={"verified_scans": 2})) is None
        job = maybe_retrain(session, env.project_id, policy)
        assert job is not None and job.status is JobStatus.queued
        assert job.payload["options"]["member_names"] == ["unet_tiny"]
        assert "retrain policy" in job.message
        assert maybe_retrain(session, env.project_id, policy) is None  # one is queued already
        job.status = JobStatus.cancelled
        session.commit()
        # counting restarts at that job: nothing was labelled since
        assert due(session, env.project_id, policy) is None


def test_corrected_pixels_start_a_retrain(env: Env) -> None:
    policy = RetrainPolicy(corrected_pixels=1000)
    scan = env.scans()[1]
    with env.ctx.db.session_factory() as session:
        assert due(session, env.project_id, policy) is None
        for pixels in (600, 500):
            session.add(
                AnnotationEvent(
                    user_id=env.user_id,
                    scan_id=scan.id,
                    tool="brush",
                    pixels_changed=pixels,
                    active_seconds=5.0,
                )
            )
        session.commit()
        assert "1100 corrected pixel(s)" in str(due(session, env.project_id, policy))
