"""User administration (admins only)."""

from __future__ import annotations

from fastapi import APIRouter, status

from ..deps import AdminUser, CuratorUser, SessionDep
from ..errors import PROBLEM_RESPONSES, Problem
from ..schemas.users import UserBrief, UserCreate, UserRead, UserUpdate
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


@router.get("/assignable", response_model=list[UserBrief])
def assignable_users(user: CuratorUser, session: SessionDep) -> list[UserBrief]:
    """Active annotators and curators, whom review items can be assigned to (curators)."""
    return [UserBrief.model_validate(u) for u in service.assignable_users(session)]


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
