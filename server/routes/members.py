"""Project members: who works in a project and with which role (curators manage them)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path, status

from ..deps import ProjectCurator, ProjectMember, SessionDep
from ..errors import PROBLEM_RESPONSES, Problem, Responses
from ..schemas.members import MemberCreate, MemberRead
from ..schemas.users import USER_NAME_PATTERN
from ..services import members as service
from .params import PathId

router = APIRouter(
    prefix="/projects/{project_id}/members", tags=["projects"], responses=PROBLEM_RESPONSES
)
NOT_FOUND: Responses = {404: {"model": Problem, "description": "unknown project (or not a member)"}}
LAST_CURATOR: Responses = {
    409: {"model": Problem, "description": "it would leave the project without a curator"}
}


@router.get("", response_model=list[MemberRead], responses=NOT_FOUND)
def list_members(project_id: PathId, user: ProjectMember, session: SessionDep) -> list[MemberRead]:
    """The project's members with their project role, by name."""
    return service.list_members(session, project_id=project_id)


@router.post(
    "",
    response_model=MemberRead,
    responses={
        **NOT_FOUND,
        **LAST_CURATOR,
        422: {"model": Problem, "description": "no user of that name, or a bad role"},
    },
)
def add_member(
    project_id: PathId, body: MemberCreate, user: ProjectCurator, session: SessionDep
) -> MemberRead:
    """Add a user to the project with a role, or change a member's role (curators)."""
    return service.add_member(session, project_id=project_id, user_name=body.user, role=body.role)


@router.delete(
    "/{user_name}",
    status_code=status.HTTP_204_NO_CONTENT,
    responses={**NOT_FOUND, **LAST_CURATOR},
)
def remove_member(
    project_id: PathId,
    user_name: Annotated[
        str, Path(pattern=USER_NAME_PATTERN, description="the member's user name")
    ],
    user: ProjectCurator,
    session: SessionDep,
) -> None:
    """Remove a member (curators); their open review items go back to the queue. The last
    curator cannot be removed (409)."""
    service.remove_member(session, project_id=project_id, user_name=user_name)
