"""Model versions of a project's ensemble: list with metrics, import, promote, retire."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, File, Form, Query, UploadFile, status

from ..db import ModelStatus
from ..deps import (
    ModelCurator,
    ModelMember,
    ProjectCurator,
    ProjectMember,
    SessionDep,
    SettingsDep,
    StorageDep,
)
from ..errors import PROBLEM_RESPONSES, Problem, Responses
from ..schemas.models import ModelVersionRead
from ..services import jobs as jobs_service
from ..services import model_import
from ..services import models as service
from .params import PathId

router = APIRouter(tags=["models"], responses=PROBLEM_RESPONSES)
NOT_FOUND: Responses = {404: {"model": Problem, "description": "unknown project or model version"}}


@router.get(
    "/projects/{project_id}/models", response_model=list[ModelVersionRead], responses=NOT_FOUND
)
def list_models(
    project_id: PathId, user: ProjectMember, session: SessionDep, status: ModelStatus | None = None
) -> list[ModelVersionRead]:
    """The project's model versions, newest first, with their metrics."""
    rows = service.list_models(session, project_id=project_id, status=status)
    return [ModelVersionRead.model_validate(r) for r in rows]


@router.post(
    "/projects/{project_id}/models",
    response_model=ModelVersionRead,
    status_code=status.HTTP_201_CREATED,
    responses={
        **NOT_FOUND,
        422: {"model": Problem, "description": "a file is no member checkpoint or does not fit"},
    },
)
def import_model(
    project_id: PathId,
    user: ProjectCurator,
    session: SessionDep,
    storage: StorageDep,
    files: Annotated[
        list[UploadFile],
        File(description="one member checkpoint (.pt, as `spherelabel train` writes) per member"),
    ],
    name: Annotated[str, Form(max_length=128, description="the version's name")] = "",
) -> ModelVersionRead:
    """Import an ensemble trained elsewhere as a candidate version (multipart). Each file is
    read without running pickled code and checked against the project (classes, grid, stack,
    tiling): the first mismatch is a 422 naming the file. Promote the version to use it."""
    uploads = [
        model_import.Upload(f.filename or f"file {i + 1}", f.file) for i, f in enumerate(files)
    ]
    row = model_import.import_model_version(
        session, storage, project_id=project_id, uploads=uploads, name=name
    )
    return ModelVersionRead.model_validate(row)


@router.get("/models/{model_id}", response_model=ModelVersionRead, responses=NOT_FOUND)
def get_model(model_id: PathId, user: ModelMember, session: SessionDep) -> ModelVersionRead:
    return ModelVersionRead.model_validate(service.get_model(session, model_id=model_id))


@router.post(
    "/models/{model_id}/promote",
    response_model=ModelVersionRead,
    responses={**NOT_FOUND, 409: {"model": Problem}},
)
def promote(
    model_id: PathId,
    user: ModelCurator,
    session: SessionDep,
    settings: SettingsDep,
    refresh: Annotated[
        bool,
        Query(
            description="predict the scans people have not fully labelled with this version "
            "(the review queue follows), as a training's promotion does"
        ),
    ] = True,
) -> ModelVersionRead:
    """Make this version the active one; the previously active version is retired. Unless it
    was active already (or ``refresh=false``), predict jobs of the scans not fully labelled are
    queued in the same transaction (``GET /jobs?type=predict``)."""
    if not refresh:
        return ModelVersionRead.model_validate(service.promote(session, model_id=model_id))
    row, job_ids = service.promote_and_refresh(session, model_id=model_id, user_id=user.id)
    jobs_service.enqueue(settings, job_ids)
    return ModelVersionRead.model_validate(row)


@router.post("/models/{model_id}/retire", response_model=ModelVersionRead, responses=NOT_FOUND)
def retire(model_id: PathId, user: ModelCurator, session: SessionDep) -> ModelVersionRead:
    return ModelVersionRead.model_validate(service.retire(session, model_id=model_id))
