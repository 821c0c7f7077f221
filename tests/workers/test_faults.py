"""Faults: a worker killed mid-training, shutdown, cancel, a deleted scan.

The kill tests run ``spherelabel worker`` as a real subprocess in its own process group, as an
operator or an orchestrator would, and kill the whole group.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
import sqlalchemy as sa

from contracts.jobs import ExportPayload, PredictPayload, RefinePayload
from contracts.queue import build_huey
from server.db import Job, JobStatus, JobType, ModelStatus
from server.services import jobs as jobs_service
from server.services import scans as scans_service
from workers.context import WorkerContext
from workers.member_jobs import child_ids
from workers.sweep import sweep

from .conftest import Env, fast_config, worker_env
from .test_training import train, versions


def wait_for(what: str, cond: Callable[[], bool], timeout_s: float = 90.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return
        time.sleep(0.1)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


@contextmanager
def worker(env: Env, folder: Path, **config: object) -> Iterator[subprocess.Popen[bytes]]:
    """``spherelabel worker`` in its own process group; killed (the group) on exit."""
    log = (folder / f"worker-{time.monotonic_ns()}.log").open("wb")
    proc = subprocess.Popen(
        [sys.executable, "-m", "app.main", "worker", "-v"],
        env=worker_env(env.ctx.settings, **config),
        cwd=folder,
        stdout=log,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    try:
        yield proc
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
        log.close()


def member_training(env: Env, parent_id: int) -> Callable[[], bool]:
    """True once a member of ``parent_id`` runs and has reported an epoch."""

    def check() -> bool:
        parent = env.job(parent_id)
        return any(
            (m := env.job(i)).status is JobStatus.running and m.progress > 0
            for i in child_ids(parent)
        )

    return check


@pytest.mark.slow
def test_sigkill_mid_training_leaves_no_version_and_the_member_is_retried(
    env: Env, tmp_path: Path
) -> None:
    train(env, epochs=1, refresh=False)
    env.drain()
    (v1,) = versions(env)
    parent_id = train(env, epochs=15, patience=15, refresh=False, member_names=["unet_tiny"])
    with worker(env, tmp_path, max_attempts=2) as proc:
        wait_for("a member to train", member_training(env, parent_id))
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    (member_id,) = child_ids(env.job(parent_id))
    member = env.job(member_id)
    assert member.status is JobStatus.running and member.attempts == 1  # nobody knows yet
    assert env.job(parent_id).status is JobStatus.running
    (only,) = versions(env)  # no partial version, the active one untouched
    assert only.id == v1.id and only.status is ModelStatus.active
    assert "weights_sha256" not in member.result

    with worker(env, tmp_path, max_attempts=2):  # its reaper finds the stale heartbeat
        wait_for("the training to finish", lambda: env.job(parent_id).status.finished, 150)
    parent, member = env.job(parent_id), env.job(member_id)
    assert parent.status is JobStatus.succeeded, (parent.message, parent.error)
    assert member.attempts == 2 and "stopped heartbeating" in member.log
    assert len(versions(env)) == 2 and versions(env)[1].job_id == parent_id


@pytest.mark.slow
def test_a_lost_member_out_of_attempts_fails_the_training_with_the_reason(
    env: Env, tmp_path: Path
) -> None:
    parent_id = train(env, epochs=15, patience=15, refresh=False)
    with worker(env, tmp_path, max_attempts=1) as proc:
        wait_for("a member to train", member_training(env, parent_id))
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    reaper = WorkerContext(env.ctx.settings, fast_config(max_attempts=1, stale_after_s=1.0))
    huey = build_huey(env.ctx.settings.huey_url)
    wait_for(
        "the reaper to give up",
        lambda: bool(sweep(reaper, huey).failed) or env.job(parent_id).status.finished,
        30,
    )
    parent = env.job(parent_id)
    assert parent.status is JobStatus.failed
    assert "stopped heartbeating" in parent.message and "given up" in parent.message
    assert versions(env) == []
    reaper.close()


@pytest.mark.slow
def test_sigterm_puts_the_running_job_back_on_the_queue(env: Env, tmp_path: Path) -> None:
    if env.backend != "embedded":
        pytest.skip("the shutdown path does not depend on the backend")
    parent_id = train(env, epochs=15, patience=15, refresh=False, member_names=["unet_tiny"])
    with worker(env, tmp_path) as proc:
        wait_for("a member to train", member_training(env, parent_id))
        os.killpg(proc.pid, signal.SIGTERM)
        assert proc.wait(timeout=30) == 0
    (member_id,) = child_ids(env.job(parent_id))
    member = env.job(member_id)
    assert member.status is JobStatus.queued and "worker shutdown" in member.log
    env.drain()  # another worker takes it up at once, without waiting for a stale heartbeat
    assert env.job(parent_id).status is JobStatus.succeeded
    assert env.job(member_id).attempts == 2


def test_cancel_stops_a_running_training_within_seconds(env: Env) -> None:
    parent_id = train(env, epochs=200, patience=200, refresh=False)
    runner = threading.Thread(target=env.drain, kwargs={"timeout_s": 120}, daemon=True)
    runner.start()
    wait_for("a member to train", member_training(env, parent_id))
    with env.ctx.db.session_factory() as session:
        jobs_service.cancel_job(session, job_id=parent_id)
    t0 = time.monotonic()
    wait_for("the cancel", lambda: env.job(parent_id).status.finished, 10)
    assert time.monotonic() - t0 < 5
    runner.join(timeout=30)
    assert env.job(parent_id).status is JobStatus.cancelled
    assert all(env.job(i).status is JobStatus.cancelled for i in child_ids(env.job(parent_id)))
    assert versions(env) == []


def test_jobs_of_a_deleted_scan_fail_cleanly(env: Env) -> None:
    gone, keep, *_ = env.scans()
    refine = env.submit(JobType.refine, RefinePayload(scan_id=gone.id), scan_id=gone.id)
    export = env.submit(JobType.export, ExportPayload(scan_ids=[gone.id, keep.id], format="ply"))
    predict = env.submit(
        JobType.predict, PredictPayload(project_id=env.project_id, scan_ids=[gone.id])
    )
    with env.ctx.db.session_factory() as session:
        scans_service.delete_scan(session, scan_id=gone.id)
    # the scan's own unfinished jobs stay in the history, failed, without the scan
    own = env.job(refine)
    assert own.status is JobStatus.failed and own.scan_id is None
    assert "the scan was deleted" in own.message
    env.drain()
    assert env.job(export).status is JobStatus.failed
    assert f"scan {gone.id} was deleted" in env.job(export).message
    assert env.job(predict).status is JobStatus.failed
    assert "no longer exist" in env.job(predict).message
    with env.ctx.db.session_factory() as session:
        left = session.scalars(sa.select(Job.status).where(Job.project_id == env.project_id))
        assert all(s.finished for s in left)
