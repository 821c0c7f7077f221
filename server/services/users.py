"""Accounts and tokens: creating users, logging in, long-lived API tokens, revocation."""

from __future__ import annotations

from contextlib import nullcontext
from datetime import timedelta

import sqlalchemy as sa
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from ..db import ApiToken, Role, TokenKind, User, utcnow
from ..db.session import begin_write
from ..errors import Conflict, NotFound, Unauthorized
from ..login_guard import LoginGuard
from ..security import hash_password, new_token, token_digest, verify_password
from ..settings import Settings


def create_user(session: Session, *, name: str, role: Role, password: str | None) -> User:
    password_hash = hash_password(password) if password else None  # before any transaction
    begin_write(session)
    user = User(name=name, role=role, password_hash=password_hash)
    session.add(user)
    try:
        session.commit()
    except IntegrityError:
        session.rollback()
        raise Conflict(f"a user named {name!r} exists already") from None
    return user


def get_user(session: Session, *, user_id: int) -> User:
    user = session.get(User, user_id)
    if user is None:
        raise NotFound(f"user {user_id} does not exist")
    return user


def list_users(session: Session) -> list[User]:
    return list(session.scalars(sa.select(User).order_by(User.id)))


def update_user(
    session: Session,
    *,
    user_id: int,
    role: Role | None = None,
    active: bool | None = None,
    password: str | None = None,
) -> User:
    password_hash = None if password is None else hash_password(password)  # outside the write
    begin_write(session)
    user = get_user(session, user_id=user_id)
    if role is not None:
        user.role = role
    if active is not None:
        user.active = active
    if password_hash is not None:
        user.password_hash = password_hash
    session.commit()
    return user


def _issue(
    session: Session,
    settings: Settings,
    *,
    user: User,
    name: str,
    kind: TokenKind,
    expires: timedelta | None,
) -> tuple[str, ApiToken]:
    token = new_token()
    begin_write(session)
    row = ApiToken(
        user_id=user.id,
        name=name,
        kind=kind,
        digest=token_digest(token, settings.secret_bytes()),
        prefix=token[:12],
        expires_at=None if expires is None else utcnow() + expires,
    )
    session.add(row)
    session.commit()
    return token, row


def login(
    session: Session,
    settings: Settings,
    *,
    name: str,
    password: str,
    guard: LoginGuard | None = None,
    address: str | None = None,
) -> tuple[str, ApiToken]:
    """A session token for valid credentials; the same error for unknown user and bad password.

    With ``guard``: 429 while the user or ``address`` must wait after failures, and the hash runs
    in one of its bounded slots. The read ends before the slow hash and the token insert starts
    its own write transaction, so concurrent logins never upgrade a stale read snapshot.
    """
    if guard is not None:
        guard.check(name, address)
    user = session.scalar(sa.select(User).where(User.name == name))
    session.commit()  # no transaction open across the hash
    with guard.hash_slot() if guard is not None else nullcontext():
        ok = verify_password(user.password_hash if user else None, password)
    if not ok or user is None:
        if guard is not None:
            guard.failed(name, address)
        raise Unauthorized("wrong user name or password")
    if not user.active:
        raise Unauthorized(f"user {name!r} is deactivated")
    if guard is not None:
        guard.succeeded(name, address)
    return _issue(
        session,
        settings,
        user=user,
        name="login",
        kind=TokenKind.session,
        expires=timedelta(hours=settings.session_hours),
    )


def create_api_token(
    session: Session, settings: Settings, *, user: User, name: str, expires_days: int | None
) -> tuple[str, ApiToken]:
    expires = None if expires_days is None else timedelta(days=expires_days)
    return _issue(session, settings, user=user, name=name, kind=TokenKind.api, expires=expires)


def list_tokens(session: Session, *, user: User) -> list[ApiToken]:
    return list(
        session.scalars(
            sa.select(ApiToken).where(ApiToken.user_id == user.id).order_by(ApiToken.id)
        )
    )


def revoke_token(session: Session, *, user: User, token_id: int) -> None:
    begin_write(session)
    row = session.get(ApiToken, token_id)
    if row is None or row.user_id != user.id:
        raise NotFound(f"token {token_id} does not exist")
    if row.revoked_at is None:
        row.revoked_at = utcnow()
        session.commit()


def revoke_by_secret(session: Session, settings: Settings, *, token: str) -> None:
    begin_write(session)
    row = session.scalar(
        sa.select(ApiToken).where(ApiToken.digest == token_digest(token, settings.secret_bytes()))
    )
    if row is not None and row.revoked_at is None:
        row.revoked_at = utcnow()
        session.commit()
