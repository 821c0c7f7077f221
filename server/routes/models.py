"""Model versions of a project's ensemble: list with metrics, promote, retire."""

from __future__ import annotations

from fastapi import APIRouter

from ..db import ModelStatus
from ..deps import ModelCurator, ModelMember, ProjectMember, SessionDep
from ..errors import PROBLEM_RESPONSES, Problem, Responses
from ..schemas.models import ModelVersionRead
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


@router.get("/models/{model_id}", response_model=ModelVersionRead, responses=NOT_FOUND)
def get_model(model_id: PathId, user: ModelMember, session: SessionDep) -> ModelVersionRead:
    return ModelVersionRead.model_validate(service.get_model(session, model_id=model_id))


@router.post(
    "/models/{model_id}/promote",
    response_model=ModelVersionRead,
    responses={**NOT_FOUND, 409: {"model": Problem}},
)
def promote(model_id: PathId, user: ModelCurator, session: SessionDep) -> ModelVersionRead:
    """Make this version the active one; the previously active version is retired."""
    return ModelVersionRead.model_validate(service.promote(session, model_id=model_id))


@router.post("/models/{model_id}/retire", response_model=ModelVersionRead, responses=NOT_FOUND)
def retire(model_id: PathId, user: ModelCurator, session: SessionDep) -> ModelVersionRead:
    return ModelVersionRead.model_validate(service.retire(session, model_id=model_id))
