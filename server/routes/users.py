"""User administration (admins only)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query, status

from ..deps import AdminUser, BodyCurator, SessionDep
from ..errors import PROBLEM_RESPONSES, Problem
from ..schemas.ids import MAX_ID
from ..schemas.users import UserBrief, UserCreate, UserRead, UserUpdate
from ..services import members as members_service
from ..services import users as service
from .params import PathId

router = APIRouter(prefix="/users", tags=["users"], responses=PROBLEM_RESPONSES)


@router.get("", response_model=list[UserRead])
def list_users(admin: AdminUser, session: SessionDep) -> list[UserRead]:
    return [UserRead.model_validate(u) for u in service.list_users(session)]


@router.post(
    "",
    response_model=UserRead,
    status_code=status.HTTP_201_CREATED,
    responses={409: {"model": Problem, "description": "the name is taken"}},
)
def create_user(body: UserCreate, admin: AdminUser, session: SessionDep) -> UserRead:
    user = service.create_user(session, name=body.name, role=body.role, password=body.password)
    return UserRead.model_validate(user)


@router.get("/assignable", response_model=list[UserBrief], responses={404: {"model": Problem}})
def assignable_users(
    user: BodyCurator,
    session: SessionDep,
    project_id: Annotated[
        int | None,
        Query(
            ge=1,
            le=MAX_ID,
            description="the members of this project (default: of every "
            "project the caller curates; admins: every active user)",
        ),
    ] = None,
) -> list[UserBrief]:
    """Active members whom review items can be assigned to (curators)."""
    return [
        UserBrief.model_validate(u)
        for u in members_service.assignable_users(session, user=user, project_id=project_id)
    ]


@router.get("/{user_id}", response_model=UserRead, responses={404: {"model": Problem}})
def get_user(user_id: PathId, admin: AdminUser, session: SessionDep) -> UserRead:
    return UserRead.model_validate(service.get_user(session, user_id=user_id))


@router.patch("/{user_id}", response_model=UserRead, responses={404: {"model": Problem}})
def update_user(
    user_id: PathId, body: UserUpdate, admin: AdminUser, session: SessionDep
) -> UserRead:
    """Change a user's role, deactivate them or set a new password."""
    user = service.update_user(
        session, user_id=user_id, role=body.role, active=body.active, password=body.password
    )
    return UserRead.model_validate(user)
