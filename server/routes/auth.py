"""Authentication: login for a bearer token, the current user, long-lived API tokens."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Request, status
from fastapi.security import OAuth2PasswordRequestForm

from ..deps import AnnotatorUser, SessionDep, SettingsDep, TokenDep
from ..errors import PROBLEM_RESPONSES, Problem
from ..schemas.users import ApiTokenCreate, ApiTokenCreated, ApiTokenRead, LoginToken, UserRead
from ..services import users as service
from .params import PathId

router = APIRouter(prefix="/auth", tags=["auth"])


@router.post(
    "/login",
    response_model=LoginToken,
    responses={
        401: {"model": Problem, "description": "wrong user name or password"},
        429: {"model": Problem, "description": "too many failed logins: wait Retry-After s"},
        503: {"model": Problem, "description": "busy (many logins at once): retry after"},
    },
)
def login(
    form: Annotated[OAuth2PasswordRequestForm, Depends()],
    request: Request,
    session: SessionDep,
    settings: SettingsDep,
) -> LoginToken:
    """Exchange a user name and password (form fields) for a session bearer token.

    Failed logins are throttled per user name and per client address: after a few, the next
    attempt must wait (429 with Retry-After, doubling with each failure)."""
    token, row = service.login(
        session,
        settings,
        name=form.username,
        password=form.password,
        guard=request.app.state.login_guard,
        address=request.client.host if request.client else None,
    )
    return LoginToken(access_token=token, expires_at=row.expires_at)


@router.post("/logout", status_code=status.HTTP_204_NO_CONTENT, responses=PROBLEM_RESPONSES)
def logout(
    user: AnnotatorUser, session: SessionDep, settings: SettingsDep, token: TokenDep
) -> None:
    """Revoke the token this request was made with."""
    assert token is not None  # the user guard rejected requests without one
    service.revoke_by_secret(session, settings, token=token)


@router.get("/me", response_model=UserRead, responses=PROBLEM_RESPONSES)
def me(user: AnnotatorUser) -> UserRead:
    """The user the token belongs to."""
    return UserRead.model_validate(user)


@router.post(
    "/tokens",
    response_model=ApiTokenCreated,
    status_code=status.HTTP_201_CREATED,
    responses=PROBLEM_RESPONSES,
)
def create_token(
    body: ApiTokenCreate, user: AnnotatorUser, session: SessionDep, settings: SettingsDep
) -> ApiTokenCreated:
    """A long-lived API token for batch use (scripts, CI). The secret is returned only here."""
    token, row = service.create_api_token(
        session, settings, user=user, name=body.name, expires_days=body.expires_days
    )
    return ApiTokenCreated.model_validate(
        {**ApiTokenRead.model_validate(row).model_dump(), "token": token}
    )


@router.get("/tokens", response_model=list[ApiTokenRead], responses=PROBLEM_RESPONSES)
def list_tokens(user: AnnotatorUser, session: SessionDep) -> list[ApiTokenRead]:
    """The caller's tokens (never their secrets)."""
    return [ApiTokenRead.model_validate(t) for t in service.list_tokens(session, user=user)]


@router.delete(
    "/tokens/{token_id}",
    status_code=status.HTTP_204_NO_CONTENT,
    responses={**PROBLEM_RESPONSES, 404: {"model": Problem}},
)
def revoke_token(token_id: PathId, user: AnnotatorUser, session: SessionDep) -> None:
    """Revoke one of the caller's tokens."""
    service.revoke_token(session, user=user, token_id=token_id)
