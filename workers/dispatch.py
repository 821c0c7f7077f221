"""Job type -> task: what a worker does with a job id it takes from the queue.

``run_job`` reads the row; a row that is gone (its scan or project was deleted, which cascades)
or not queued (taken by another worker, cancelled, finished: a duplicate delivery) is left alone.
Each task claims the row and runs the job type's body in the common runtime (``jobrun``), so
exactly one worker runs it.

=========  =======================================================================
ingest     pose, projection, features, cube (previews: the server renders them on demand); then
           a predict job when the project has an active model (``ingest``)
features   the same with the job's FeatureParams overrides
train      plan + one child job per member (``workers.training``), then the join
predict    predictions, pseudo-labels, uncertainty, review items (``predicting``)
evaluate   scores against the newest human labels (``predicting``)
refine     3D kNN / Random-Forest refinement -> a ``refined`` label version
export     labelled clouds and refined masks as blobs (``pointclouds``)
=========  =======================================================================
"""

from __future__ import annotations

import logging
from collections.abc import Callable

from server.db import Job, JobStatus, JobType

from .context import WorkerContext

log = logging.getLogger("spherelabel.worker")

Task = Callable[[WorkerContext, Job], None]


def _ingest(ctx: WorkerContext, job: Job) -> None:
    from .ingest import run_ingest

    run_ingest(ctx, job)


def _train(ctx: WorkerContext, job: Job) -> None:
    from .member_jobs import is_member
    from .training import run_member, run_parent

    (run_member if is_member(job) else run_parent)(ctx, job)


def _predict(ctx: WorkerContext, job: Job) -> None:
    from .predicting import run_predict

    run_predict(ctx, job)


def _evaluate(ctx: WorkerContext, job: Job) -> None:
    from .predicting import run_evaluate

    run_evaluate(ctx, job)


def _refine(ctx: WorkerContext, job: Job) -> None:
    from .pointclouds import run_refine

    run_refine(ctx, job)


def _export(ctx: WorkerContext, job: Job) -> None:
    from .pointclouds import run_export

    run_export(ctx, job)


TASKS: dict[JobType, Task] = {
    JobType.ingest: _ingest,
    JobType.features: _ingest,
    JobType.train: _train,
    JobType.predict: _predict,
    JobType.evaluate: _evaluate,
    JobType.refine: _refine,
    JobType.export: _export,
}


def dispatch(job: Job) -> Task:
    """The task of a job row."""
    return TASKS[job.type]


def run_job(ctx: WorkerContext, job_id: int) -> None:
    """Run queued job ``job_id`` (see the module docstring)."""
    with ctx.db.session_factory() as session:
        job = session.get(Job, job_id)
        if job is not None:
            session.expunge(job)
    if job is None:
        log.info("job %s no longer exists (deleted with its scan or project)", job_id)
        return
    if job.status is not JobStatus.queued:
        log.info("job %s is %s: nothing to do", job_id, job.status.value)
        return
    dispatch(job)(ctx, job)
