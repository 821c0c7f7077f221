"""Engines and sessions, created by the app (or a worker) from Settings — never at import.

SQLite runs in WAL mode (readers never block the writer) with a busy timeout. The driver's own
implicit transactions are switched off so SQLAlchemy emits BEGIN itself: a write transaction can
then start as ``BEGIN IMMEDIATE`` (see ``begin_write``), which queues concurrent writers on the busy
timeout instead of failing when a read snapshot would have to be upgraded.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import sqlalchemy as sa
from sqlalchemy import event
from sqlalchemy.engine import URL, Engine, make_url
from sqlalchemy.exc import DisconnectionError
from sqlalchemy.orm import Session, sessionmaker

from ..settings import Settings

_BEGIN_OPTION = "spherelabel_sqlite_begin"
PING_AFTER_IDLE_S = 10.0


def create_db_engine(url: str | URL, *, busy_timeout_s: float = 30.0, **kwargs: Any) -> Engine:
    """An engine for ``url``; SQLite gets WAL, foreign keys, a busy timeout and explicit BEGIN."""
    url = make_url(url)
    if url.get_backend_name() != "sqlite":
        kwargs.setdefault("pool_size", 10)
        kwargs.setdefault("max_overflow", 20)
        engine = sa.create_engine(url, **kwargs)
        if not kwargs.get("pool_pre_ping"):
            _ping_when_idle(engine)
        return engine
    if url.database and url.database != ":memory:":
        Path(url.database).parent.mkdir(parents=True, exist_ok=True)
    kwargs.setdefault("connect_args", {"timeout": busy_timeout_s, "check_same_thread": False})
    engine = sa.create_engine(url, **kwargs)

    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_conn: Any, _record: Any) -> None:
        dbapi_conn.isolation_level = None  # SQLAlchemy, not the driver, begins transactions
        cur = dbapi_conn.cursor()
        cur.execute("PRAGMA journal_mode=WAL")
        cur.execute("PRAGMA synchronous=NORMAL")
        cur.execute("PRAGMA foreign_keys=ON")
        cur.execute(f"PRAGMA busy_timeout={int(busy_timeout_s * 1000)}")
        cur.close()

    @event.listens_for(engine, "begin")
    def _on_begin(conn: sa.Connection) -> None:
        conn.exec_driver_sql(f"BEGIN {conn.get_execution_options().get(_BEGIN_OPTION, '')}")

    return engine


def _ping_when_idle(engine: Engine) -> None:
    """Check a pooled connection before use only if it sat idle for PING_AFTER_IDLE_S.

    ``pool_pre_ping`` would cost a round trip per checkout (two per request: the auth read
    ends its transaction); a connection in steady use does not need it, and one the server
    dropped while idle is replaced here instead of failing a request.
    """

    @event.listens_for(engine, "checkin")
    def _checkin(_dbapi_conn: Any, record: Any) -> None:
        record.info["idle_since"] = time.monotonic()

    @event.listens_for(engine, "checkout")
    def _checkout(dbapi_conn: Any, record: Any, _proxy: Any) -> None:
        since = record.info.get("idle_since")
        if since is None or time.monotonic() - since < PING_AFTER_IDLE_S:
            return
        try:
            cur = dbapi_conn.cursor()
            cur.execute("SELECT 1")
            cur.close()
            dbapi_conn.rollback()
        except Exception as exc:  # the driver's own error type: any failure means a dead link
            raise DisconnectionError("stale pooled connection") from exc


def rows_affected(result: sa.Result[Any]) -> int:
    """Rows an UPDATE/DELETE matched (what the conditional UPDATEs of the services test)."""
    return int(cast(sa.CursorResult[Any], result).rowcount)


def begin_write(session: Session) -> None:
    """Start a write transaction now (ending any read-only one), as BEGIN IMMEDIATE on SQLite.

    Call it before the first statement of a read-modify-write use case so SQLite writers wait for
    each other on the busy timeout; on PostgreSQL it only ends the previous transaction. The
    scan a route guard read (``members.require_for``) is expired: a read-modify-write reads it
    again inside the write transaction, not as it was before.
    """
    if session.in_transaction():
        session.commit()
    guarded = session.info.pop("guarded_scan", None)
    if guarded is not None:
        session.expire(guarded)
    if session.get_bind().dialect.name == "sqlite":
        session.connection(execution_options={_BEGIN_OPTION: "IMMEDIATE"})


@dataclass
class Database:
    """The engine and session factory of one app or worker process."""

    engine: Engine
    session_factory: sessionmaker[Session]

    @classmethod
    def from_settings(cls, settings: Settings) -> Database:
        engine = create_db_engine(
            settings.sqlalchemy_url, busy_timeout_s=settings.sqlite_busy_timeout_s
        )
        return cls(engine, sessionmaker(engine, expire_on_commit=False))

    def dispose(self) -> None:
        self.engine.dispose()
