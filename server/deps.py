"""FastAPI dependencies, as ``Annotated`` aliases: ``SessionDep``, ``SettingsDep``, ``StorageDep``,
``CurrentUser`` and the role guards ``AnnotatorUser`` < ``CuratorUser`` < ``AdminUser``.

The app factory puts the settings, the database and the storage on ``app.state``; nothing here is
created at import. Each role guard carries ``required_role`` so the OpenAPI
(``x-required-role``) and the route-walk test can tell what every operation needs.
"""

from __future__ import annotations

from collections.abc import AsyncIterator, Callable, Coroutine
from datetime import timedelta
from typing import Annotated

import sqlalchemy as sa
from fastapi import Depends, Query, Request
from fastapi.dependencies.models import Dependant
from fastapi.security import OAuth2PasswordBearer
from sqlalchemy.exc import OperationalError
from sqlalchemy.orm import Session

from .db import ApiToken, Role, TokenKind, User, utcnow
from .db.session import Database, begin_write
from .errors import Forbidden, Unauthorized
from .security import token_digest
from .settings import Settings
from .storage import Storage

API_PREFIX = "/api/v1"
oauth2_scheme = OAuth2PasswordBearer(tokenUrl=f"{API_PREFIX}/auth/login", auto_error=False)
_TOUCH_EVERY = timedelta(minutes=10)


# Dependencies that do no I/O are ``async def``: FastAPI runs sync ones in the thread pool, and
# a thread hop per trivial dependency is measurable on the layer routes.


async def get_app_settings(request: Request) -> Settings:
    settings: Settings = request.app.state.settings
    return settings


async def get_database(request: Request) -> Database:
    db: Database = request.app.state.db
    return db


async def get_storage(request: Request) -> Storage:
    storage: Storage = request.app.state.storage
    return storage


async def get_session(db: Annotated[Database, Depends(get_database)]) -> AsyncIterator[Session]:
    """A session per request; the routes' work runs in the thread pool, closing is a pool return."""
    with db.session_factory() as session:
        yield session


SettingsDep = Annotated[Settings, Depends(get_app_settings)]
DatabaseDep = Annotated[Database, Depends(get_database)]
StorageDep = Annotated[Storage, Depends(get_storage)]
SessionDep = Annotated[Session, Depends(get_session)]
TokenDep = Annotated[str | None, Depends(oauth2_scheme)]


def user_for_token(session: Session, settings: Settings, token: str | None) -> User:
    """The active user owning ``token``; Unauthorized otherwise. Ends the read transaction."""
    if not token:
        raise Unauthorized("not authenticated: send 'Authorization: Bearer <token>'")
    row = session.scalar(
        sa.select(ApiToken).where(ApiToken.digest == token_digest(token, settings.secret_bytes()))
    )
    now = utcnow()
    if row is None or row.revoked_at is not None:
        raise Unauthorized("invalid or revoked token")
    if row.expires_at is not None and row.expires_at <= now:
        raise Unauthorized("token expired; log in again")
    if not row.user.active:
        raise Unauthorized(f"user {row.user.name!r} is deactivated")
    user = row.user
    stale_touch = row.kind is TokenKind.api and (
        row.last_used_at is None or now - row.last_used_at > _TOUCH_EVERY
    )
    session.commit()  # end the read: writers start their own (see db.session.begin_write)
    if stale_touch:  # throttled: a write per request would serialise every request on SQLite
        try:
            begin_write(session)
            session.execute(
                sa.update(ApiToken).where(ApiToken.id == row.id).values(last_used_at=now)
            )
            session.commit()
        except OperationalError:  # busy: the timestamp is a hint, never worth a failed request
            session.rollback()
    return user


def get_current_user(session: SessionDep, settings: SettingsDep, token: TokenDep) -> User:
    return user_for_token(session, settings, token)


CurrentUser = Annotated[User, Depends(get_current_user)]


def get_stream_user(
    session: SessionDep,
    settings: SettingsDep,
    token: TokenDep,
    access_token: Annotated[
        str | None,
        Query(description="for EventSource, which cannot send headers: the bearer token"),
    ] = None,
) -> User:
    return user_for_token(session, settings, token or access_token)


def required_role(dependant: Dependant) -> str | None:
    """The role an operation's guard needs (``required_role`` of the first guard found)."""
    for dep in dependant.dependencies:
        role = getattr(dep.call, "required_role", None)
        if role is not None:
            return str(role.value)
        found = required_role(dep)
        if found:
            return found
    return None


def _role_guard(
    role: Role, source: Callable[..., User] = get_current_user
) -> Callable[[User], Coroutine[None, None, User]]:
    async def guard(user: User) -> User:
        if not user.role.allows(role):
            raise Forbidden(
                f"this needs the {role.value} role; {user.name!r} is {user.role.value}",
                required_role=role.value,
            )
        return user

    # a real object, not a string: FastAPI resolves string annotations in module globals only
    guard.__annotations__ = {"user": Annotated[User, Depends(source)], "return": User}
    guard.__name__ = f"require_{role.value}"
    guard.required_role = role  # type: ignore[attr-defined]
    return guard


require_annotator = _role_guard(Role.annotator)
require_curator = _role_guard(Role.curator)
require_admin = _role_guard(Role.admin)

require_annotator_stream = _role_guard(Role.annotator, get_stream_user)

AnnotatorUser = Annotated[User, Depends(require_annotator)]
CuratorUser = Annotated[User, Depends(require_curator)]
AdminUser = Annotated[User, Depends(require_admin)]
StreamUser = Annotated[User, Depends(require_annotator_stream)]
"""An annotator authenticated by header or ``?access_token=`` (Server-Sent Events only)."""
