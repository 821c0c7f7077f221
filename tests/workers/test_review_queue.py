"""Review items: rebuilt per scan, resolved and claimed work kept and never raised again."""

from __future__ import annotations

import numpy as np
import sqlalchemy as sa

from contracts.jobs import PredictPayload
from server.db import JobStatus, JobType, Project, Resolution, ReviewItem, ReviewStatus, User
from server.services import review as review_service
from spherelabel.review import ReviewParams, ReviewRegion, review_regions
from workers.review_queue import rebuild_scan_queue

from .conftest import Env
from .test_training import train, versions

H, W = 135, 360


def regions(*boxes: tuple[int, int, int, int]) -> list[ReviewRegion]:
    """Regions of an MI map that is 1 inside each (row0, row1, col0, col1) box (cols wrap)."""
    mi = np.zeros((H, W), np.float32)
    for r0, r1, c0, c1 in boxes:
        mi[r0:r1, np.arange(c0, c1) % W] = 1.0 - 0.001 * r0  # distinct scores
    params = ReviewParams(threshold=0.5, min_area=4, open_radius=0, close_radius=0)
    return review_regions(
        mi,
        pseudo_label=np.ones((H, W), np.uint8),
        confidence=np.full((H, W), 0.5, np.float32),
        params=params,
    )


def items(env: Env, scan_id: int) -> list[ReviewItem]:
    with env.ctx.db.session_factory() as session:
        q = sa.select(ReviewItem).where(ReviewItem.scan_id == scan_id).order_by(ReviewItem.id)
        return list(session.scalars(q))


def rebuild(env: Env, scan_id: int, found: list[ReviewRegion]) -> tuple[int, int, int, int]:
    with env.ctx.db.session_factory() as session:
        u = rebuild_scan_queue(
            session,
            project_id=env.project_id,
            scan_id=scan_id,
            model_version_id=None,
            regions=found,
            shape=(H, W),
        )
    return u.added, u.replaced, u.kept, u.suppressed


def test_rebuild_replaces_open_items_and_keeps_resolved_ones(env: Env) -> None:
    scan = env.scans()[1]
    assert rebuild(env, scan.id, regions((10, 20, 350, 370), (60, 70, 100, 120))) == (2, 0, 0, 0)
    seam, plain = items(env, scan.id)
    assert (seam.row0, seam.row1, seam.col0, seam.col1) == (10, 20, 350, 370)  # past W: wraps
    assert (plain.col0, plain.col1) == (100, 120) and plain.majority_class == 1
    with env.ctx.db.session_factory() as session:
        user = session.get(User, env.user_id)
        assert user is not None
        review_service.resolve(
            session,
            env.ctx.storage,
            item_id=seam.id,
            user=user,
            resolution=Resolution.skipped,
            label_version=None,
            accept_pseudo=False,
            base_version=None,
            note="fine",
        )
    # the next model finds the same two regions, one shifted by a pixel
    again = regions((11, 21, 351, 371), (60, 70, 100, 120), (100, 110, 200, 210))
    assert rebuild(env, scan.id, again) == (2, 1, 1, 1)
    left = items(env, scan.id)
    assert [i.id for i in left if i.status is ReviewStatus.resolved] == [seam.id]
    open_boxes = sorted((i.row0, i.col0) for i in left if i.status is ReviewStatus.open)
    assert open_boxes == [(60, 100), (100, 200)]


def test_predicting_again_does_not_re_raise_resolved_regions(env: Env) -> None:
    train(env, epochs=1, refresh=False)
    env.drain()
    (version,) = versions(env)
    scan = env.scans()[1]
    payload = PredictPayload(project_id=env.project_id, scan_ids=[scan.id])
    first = env.submit(JobType.predict, payload)
    env.drain()
    assert env.job(first).status is JobStatus.succeeded
    raised = items(env, scan.id)
    assert raised and all(i.model_version_id == version.id for i in raised)
    with env.ctx.db.session_factory() as session:
        user = session.get(User, env.user_id)
        assert user is not None
        for item in raised:
            review_service.resolve(
                session,
                env.ctx.storage,
                item_id=item.id,
                user=user,
                resolution=Resolution.accepted,
                label_version=None,
                accept_pseudo=False,
                base_version=None,
                note="",
            )
    second = env.submit(JobType.predict, payload)
    env.drain()
    job = env.job(second)
    assert job.status is JobStatus.succeeded and job.result["review_items"] == 0
    left = items(env, scan.id)
    assert {i.id for i in left} == {i.id for i in raised}
    assert all(i.status is ReviewStatus.resolved for i in left)
    assert job.result["scans"][str(scan.id)]["suppressed"] == len(raised)


def test_the_projects_review_map_chooses_the_uncertainty_the_queue_is_cut_from(env: Env) -> None:
    train(env, epochs=1, refresh=False)
    env.drain()
    scan = env.scans()[1]
    payload = PredictPayload(project_id=env.project_id, scan_ids=[scan.id])
    found = {}
    for review_map in ("mutual_info", "entropy"):
        with env.ctx.db.session_factory() as session:
            project = session.get(Project, env.project_id)
            assert project is not None
            project.review_map = review_map
            session.commit()
        job_id = env.submit(JobType.predict, payload)
        env.drain()
        job = env.job(job_id)
        assert job.status is JobStatus.succeeded, job.error
        assert job.result["review_map"] == review_map and review_map in job.log
        found[review_map] = {(i.row0, i.col0, i.row1, i.col1) for i in items(env, scan.id)}
    assert found["mutual_info"] and found["entropy"]
    assert found["mutual_info"] != found["entropy"]  # another map, other regions
