"""FastAPI dependencies, as ``Annotated`` aliases: ``SessionDep``, ``SettingsDep``, ``StorageDep``,
``CurrentUser``, the role guards ``AnnotatorUser`` < ``CuratorUser`` < ``AdminUser`` and the
project guards (``ProjectMember``, ``ProjectCurator``, ``ScanMember``, ... ``BodyCurator``).

The app factory puts the settings, the database and the storage on ``app.state``; nothing here is
created at import. Each role guard carries ``required_role`` so the OpenAPI
(``x-required-role``) and the route-walk test can tell what every operation needs; the project
guards also carry ``scope`` (``x-project-scoped``): their role is the one the user has in the
project the path names (see ``services.members``).
"""

from __future__ import annotations

import inspect
from collections.abc import AsyncIterator, Callable, Coroutine
from datetime import timedelta
from typing import Annotated, Any

import sqlalchemy as sa
from fastapi import Depends, Path, Query, Request
from fastapi.dependencies.models import Dependant
from fastapi.security import OAuth2PasswordBearer
from sqlalchemy.exc import OperationalError
from sqlalchemy.orm import Session

from .db import ApiToken, Role, TokenKind, User, utcnow
from .db.session import Database, begin_write
from .errors import Forbidden, Unauthorized
from .schemas.ids import MAX_ID
from .security import token_digest
from .services import members as members_service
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


def user_for_token(
    session: Session, settings: Settings, token: str | None, *, end_read: bool = True
) -> User:
    """The active user owning ``token``; Unauthorized otherwise. Ends the read transaction
    unless ``end_read`` is False (the caller reads on and ends it: one transaction, two round
    trips fewer)."""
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
    if end_read or stale_touch:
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


AccessToken = Annotated[
    str | None,
    Query(description="for EventSource, which cannot send headers: the bearer token"),
]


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


def _role_guard(role: Role) -> Callable[[User], Coroutine[None, None, User]]:
    async def guard(user: User) -> User:
        if not user.role.allows(role):
            raise Forbidden(
                f"this needs the {role.value} role; {user.name!r} is {user.role.value}",
                required_role=role.value,
            )
        return user

    # a real object, not a string: FastAPI resolves string annotations in module globals only
    guard.__annotations__ = {"user": Annotated[User, Depends(get_current_user)], "return": User}
    guard.__name__ = f"require_{role.value}"
    guard.required_role = role  # type: ignore[attr-defined]
    return guard


require_annotator = _role_guard(Role.annotator)
require_curator = _role_guard(Role.curator)
require_admin = _role_guard(Role.admin)

AnnotatorUser = Annotated[User, Depends(require_annotator)]
CuratorUser = Annotated[User, Depends(require_curator)]
AdminUser = Annotated[User, Depends(require_admin)]


def _project_guard(
    scope: members_service.Scope | None, role: Role, *, stream: bool = False
) -> Callable[..., User]:
    """A dependency that authenticates (header, or with ``stream`` also ``?access_token=``),
    resolves the project of the path's ``<scope>_id`` and checks the user's role there (404 for a
    non-member, 403 below ``role``; admins pass), in one thread-pool hop. With ``scope`` None it
    only authenticates: the route names the project in its body and calls
    ``members_service.require`` itself (``BodyCurator``)."""
    param = f"{scope}_id"

    def guard(session: Session, settings: Settings, token: str | None, **extra: Any) -> User:
        user = user_for_token(
            session, settings, token or extra.get("access_token"), end_read=scope is None
        )
        if scope is not None:
            members_service.require_for(
                session, user=user, scope=scope, ident=extra[param], role=role
            )
            session.commit()  # end the read: a long poll or an upload holds no snapshot
        return user

    keyword = inspect.Parameter.KEYWORD_ONLY
    params = [
        inspect.Parameter("session", keyword, annotation=SessionDep),
        inspect.Parameter("settings", keyword, annotation=SettingsDep),
        inspect.Parameter("token", keyword, annotation=TokenDep),
    ]
    if stream:
        params.append(
            inspect.Parameter("access_token", keyword, annotation=AccessToken, default=None)
        )
    if scope is not None:
        path_id: Any = Annotated[int, Path(ge=1, le=MAX_ID)]
        params.append(inspect.Parameter(param, keyword, annotation=path_id))
    guard.__signature__ = inspect.Signature(params, return_annotation=User)  # type: ignore[attr-defined]
    guard.__name__ = f"require_{role.value}_in_{scope or 'body'}_project"
    guard.required_role = role  # type: ignore[attr-defined]
    guard.scope = scope  # type: ignore[attr-defined]
    return guard


def project_guard(dependant: Dependant) -> Callable[..., User] | None:
    """The project guard among an operation's dependencies (it carries ``required_role`` and
    ``scope``: which path id names the project, None for one named in the body), or None."""
    for dep in dependant.dependencies:
        if dep.call is not None and hasattr(dep.call, "scope"):
            return dep.call
        found = project_guard(dep)
        if found:
            return found
    return None


ProjectMember = Annotated[User, Depends(_project_guard("project", Role.annotator))]
"""A member of the path's ``{project_id}`` (any role), or an admin."""
ProjectCurator = Annotated[User, Depends(_project_guard("project", Role.curator))]
"""A curator member of the path's ``{project_id}``, or an admin."""
ScanMember = Annotated[User, Depends(_project_guard("scan", Role.annotator))]
ScanCurator = Annotated[User, Depends(_project_guard("scan", Role.curator))]
ScanStreamMember = Annotated[User, Depends(_project_guard("scan", Role.annotator, stream=True))]
"""A member of the scan's project authenticated by header or ``?access_token=`` (Server-Sent
Events only)."""
JobMember = Annotated[User, Depends(_project_guard("job", Role.annotator))]
JobCurator = Annotated[User, Depends(_project_guard("job", Role.curator))]
JobStreamMember = Annotated[User, Depends(_project_guard("job", Role.annotator, stream=True))]
"""A member of the job's project authenticated by header or ``?access_token=`` (Server-Sent
Events only)."""
ItemMember = Annotated[User, Depends(_project_guard("item", Role.annotator))]
ItemCurator = Annotated[User, Depends(_project_guard("item", Role.curator))]
ModelMember = Annotated[User, Depends(_project_guard("model", Role.annotator))]
ModelCurator = Annotated[User, Depends(_project_guard("model", Role.curator))]
BodyCurator = Annotated[User, Depends(_project_guard(None, Role.curator))]
"""Authenticated; the route checks the curator role in the project(s) its body or query
names (``members_service.require``)."""
