"""Jobs: queue (features, train, predict, refine, export, evaluate), list, get, cancel, and live
progress as Server-Sent Events."""

from __future__ import annotations

import asyncio
import mimetypes
from collections.abc import AsyncIterator
from typing import Annotated

from fastapi import APIRouter, Depends, Path, Query, Response, status
from fastapi.sse import EventSourceResponse, ServerSentEvent
from starlette.concurrency import run_in_threadpool

from ..db import Job, JobStatus, JobType
from ..deps import (
    AnnotatorUser,
    BodyCurator,
    DatabaseDep,
    JobCurator,
    JobMember,
    JobStreamMember,
    SessionDep,
    SettingsDep,
    StorageDep,
)
from ..errors import PROBLEM_RESPONSES, NotFound, Problem, Responses
from ..schemas.ids import MAX_ID
from ..schemas.jobs import JobCreate, JobDetail, JobRead
from ..services import jobs as service
from .caching import file_response
from .params import PathId

router = APIRouter(prefix="/jobs", tags=["jobs"], responses=PROBLEM_RESPONSES)
NOT_FOUND: Responses = {404: {"model": Problem, "description": "unknown job (or referenced id)"}}


@router.post(
    "",
    response_model=JobRead,
    status_code=status.HTTP_201_CREATED,
    responses={**NOT_FOUND, 409: {"model": Problem}},
)
def create_job(
    body: JobCreate, user: BodyCurator, session: SessionDep, settings: SettingsDep
) -> JobRead:
    """Queue a job (a row, then the queue). Ingest jobs come with uploads. A train job's
    ``options`` are checked here (TrainOptions): a bad key or value is a 422."""
    job = service.submit_job(session, body=body, user=user, settings=settings)
    return JobRead.model_validate(job)


@router.get("", response_model=list[JobRead])
def list_jobs(
    user: AnnotatorUser,
    session: SessionDep,
    status: JobStatus | None = None,
    type: JobType | None = None,
    project_id: Annotated[int | None, Query(ge=1, le=MAX_ID)] = None,
    scan_id: Annotated[int | None, Query(ge=1, le=MAX_ID)] = None,
    parent_id: Annotated[
        int | None, Query(ge=1, le=MAX_ID, description="the member jobs of this train job")
    ] = None,
    top_level: Annotated[bool, Query(description="leave out ensemble members' jobs")] = False,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
    offset: Annotated[int, Query(ge=0, le=MAX_ID)] = 0,
) -> list[JobRead]:
    """Jobs of the user's projects, newest first (a ``project_id`` the user is not a member of
    is a 404)."""
    jobs = service.list_jobs(
        session,
        user=user,
        status=status,
        type=type,
        project_id=project_id,
        scan_id=scan_id,
        parent_id=parent_id,
        top_level=top_level,
        limit=limit,
        offset=offset,
    )
    return [JobRead.model_validate(j) for j in jobs]


@router.get("/{job_id}", response_model=JobDetail, responses=NOT_FOUND)
def get_job(job_id: PathId, user: JobMember, session: SessionDep) -> JobDetail:
    """A job with its log."""
    return JobDetail.model_validate(service.get_job(session, job_id=job_id))


@router.post(
    "/{job_id}/cancel", response_model=JobRead, responses={**NOT_FOUND, 409: {"model": Problem}}
)
def cancel_job(job_id: PathId, user: JobCurator, session: SessionDep) -> JobRead:
    """Cancel a queued job now, or ask a running one to stop; 409 if it has finished."""
    return JobRead.model_validate(service.cancel_job(session, job_id=job_id))


@router.get(
    "/{job_id}/files/{name}",
    response_class=Response,
    responses={
        200: {"content": {"application/octet-stream": {}}, "description": "the file"},
        **NOT_FOUND,
    },
)
def job_file(
    job_id: PathId,
    name: Annotated[str, Path(max_length=255, description="a name in result.files")],
    user: JobCurator,
    session: SessionDep,
    storage: StorageDep,
) -> Response:
    """Download a file an export job wrote (``result.files[].name``) as an attachment."""
    sha, _ = service.job_file(session, job_id=job_id, name=name)
    media = mimetypes.guess_type(name)[0] or "application/octet-stream"
    path = storage.path(sha)
    if not path.is_file():
        raise NotFound(f"the file {name!r} of job {job_id} is missing from the storage")
    return file_response(path, media, f'"{sha[:32]}"', immutable=True, filename=name)


def _existing_job(job_id: PathId, session: SessionDep) -> Job:
    return service.get_job(session, job_id=job_id)


@router.get(
    "/{job_id}/events",
    response_class=EventSourceResponse,
    responses={
        200: {"description": "`progress` events (JobRead as JSON), then one `end` event"},
        **NOT_FOUND,
    },
)
async def job_events(
    user: JobStreamMember,  # first: authentication and membership before the job is read
    job: Annotated[Job, Depends(_existing_job)],
    db: DatabaseDep,
    settings: SettingsDep,
) -> AsyncIterator[ServerSentEvent]:
    """Live progress as Server-Sent Events: a ``progress`` event whenever the job row changes,
    and an ``end`` event when it has finished (EventSource may pass ``?access_token=``)."""
    job_id = job.id

    def snapshot() -> JobRead:
        with db.session_factory() as session:
            return JobRead.model_validate(service.get_job(session, job_id=job_id))

    last = None
    seq = 0
    while True:
        current = await run_in_threadpool(snapshot)
        data = current.model_dump(mode="json")
        if data != last:
            seq += 1
            yield ServerSentEvent(data=data, event="progress", id=str(seq))
            last = data
        if current.status.finished:
            yield ServerSentEvent(data=data, event="end", id=str(seq + 1))
            return
        await asyncio.sleep(settings.sse_poll_s)
