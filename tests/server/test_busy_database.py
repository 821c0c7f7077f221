"""A database that gives up waiting for a lock answers 503 with Retry-After, never 500: SQLite's
"database is locked" after the busy timeout (tests/server/test_login_load.py) and PostgreSQL's
lock timeout, produced here for real on a row another connection holds."""

from __future__ import annotations

from pathlib import Path

import psycopg
import pytest
import sqlalchemy as sa
from sqlalchemy.exc import OperationalError

from server.errors import _as_problem
from tests.conftest import fresh_database


def test_a_postgresql_lock_timeout_is_503_with_retry_after(tmp_path: Path) -> None:
    with fresh_database("postgresql", tmp_path) as url:
        engine = sa.create_engine(url)
        try:
            with engine.begin() as conn:
                conn.execute(sa.text("CREATE TABLE t (id int PRIMARY KEY, v int)"))
                conn.execute(sa.text("INSERT INTO t VALUES (1, 0)"))
            holder = engine.connect()
            holder.execute(sa.text("UPDATE t SET v = 1 WHERE id = 1"))  # row locked, open
            try:
                with engine.connect() as conn, pytest.raises(OperationalError) as caught:
                    conn.execute(sa.text("SET lock_timeout = '100ms'"))
                    conn.execute(sa.text("UPDATE t SET v = 2 WHERE id = 1"))
            finally:
                holder.rollback()
                holder.close()
        finally:
            engine.dispose()
    assert isinstance(caught.value.orig, psycopg.errors.LockNotAvailable)
    status, body, headers = _as_problem(caught.value)
    assert status == 503 and body["code"] == "busy" and headers == {"Retry-After": "2"}


def test_an_unreachable_database_is_503_without_its_address_or_password() -> None:
    engine = sa.create_engine("postgresql+psycopg://u:hunter2@127.0.0.1:1/x")
    with pytest.raises(OperationalError) as caught, engine.connect():
        pass
    engine.dispose()
    status, body, headers = _as_problem(caught.value)
    assert status == 503 and body["code"] == "database_unavailable" and headers
    assert "hunter2" not in str(body) and "127.0.0.1" not in str(body)
