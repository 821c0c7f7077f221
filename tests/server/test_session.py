"""Engines: a pooled PostgreSQL connection the server dropped while idle is replaced, not failed."""

from __future__ import annotations

import time
from pathlib import Path

import psycopg
import pytest
import sqlalchemy as sa

from server.db import session as db_session
from tests.conftest import PG_ADMIN_URL, fresh_database


def test_an_idle_connection_killed_by_the_server_is_replaced(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    with fresh_database("postgresql", tmp_path) as url:
        engine = db_session.create_db_engine(url, pool_size=1, max_overflow=0)
        try:
            with engine.connect() as conn:
                pid = conn.execute(sa.text("SELECT pg_backend_pid()")).scalar_one()
            with psycopg.connect(PG_ADMIN_URL, autocommit=True) as admin:
                admin.execute("SELECT pg_terminate_backend(%s)", (pid,))
            time.sleep(0.2)
            monkeypatch.setattr(db_session, "PING_AFTER_IDLE_S", 0.0)  # "idle long enough"
            with engine.connect() as conn:  # the ping finds it dead: a fresh connection
                assert conn.execute(sa.text("SELECT pg_backend_pid()")).scalar_one() != pid
        finally:
            engine.dispose()
