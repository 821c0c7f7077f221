"""Logins under load, against a real uvicorn on loopback (its own threads, real sockets): 40 at
once on SQLite and PostgreSQL all succeed; a login while another connection holds SQLite's write
lock waits for it, or answers 503 with Retry-After once the busy timeout passes — never 500."""

from __future__ import annotations

import json
import sqlite3
import threading
import time
import urllib.error
import urllib.parse
import urllib.request
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from email.message import Message
from pathlib import Path

import pytest
from fastapi import FastAPI

from server.app import create_app
from server.db import Role
from server.services import users as users_service
from server.settings import Settings

from .conftest import app_settings, fresh_database, live, unique

LOGINS = 40


def login(url: str, name: str, password: str) -> tuple[int, Message, dict[str, object]]:
    """(status, headers (case-insensitive), JSON body) of a login."""
    data = urllib.parse.urlencode({"username": name, "password": password}).encode()
    req = urllib.request.Request(f"{url}/api/v1/auth/login", data=data, method="POST")
    try:
        with urllib.request.urlopen(req, timeout=120) as r:
            return r.status, r.headers, json.loads(r.read())
    except urllib.error.HTTPError as e:
        return e.code, e.headers, json.loads(e.read() or b"{}")


def make_users(app: FastAPI, n: int) -> list[tuple[str, str]]:
    users = []
    with app.state.db.session_factory() as session:
        for _ in range(n):
            name, password = unique("load"), "a long enough password"
            users_service.create_user(session, name=name, role=Role.annotator, password=password)
            users.append((name, password))
    return users


@pytest.fixture(params=["sqlite", "postgresql"])
def fresh_settings(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Settings]:
    with fresh_database(request.param, tmp_path) as url:
        yield app_settings(url, tmp_path)


def test_forty_logins_at_once_all_succeed(fresh_settings: Settings) -> None:
    app = create_app(fresh_settings)
    with live(app) as url:
        users = make_users(app, LOGINS)
        start = threading.Barrier(LOGINS)

        def one(user: tuple[str, str]) -> int:
            start.wait()
            return login(url, *user)[0]

        t0 = time.monotonic()
        with ThreadPoolExecutor(LOGINS) as pool:
            statuses = list(pool.map(one, users))
        print(f"{LOGINS} logins at once: {time.monotonic() - t0:.1f} s, {statuses.count(200)} ok")
    assert statuses == [200] * LOGINS, statuses


def test_a_login_during_a_long_write_waits_or_is_told_to_retry(tmp_path: Path) -> None:
    """Another process's write transaction (a train job's, simulated by a plain sqlite3
    connection holding BEGIN IMMEDIATE on the same file) blocks the token insert."""
    url_db = f"sqlite:///{tmp_path / 'test.db'}"
    settings = app_settings(url_db, tmp_path).model_copy(update={"sqlite_busy_timeout_s": 1.0})
    app = create_app(settings)
    with live(app) as url:
        ((name, password),) = make_users(app, 1)
        for hold_s, expected in ((0.4, 200), (4.0, 503)):
            writer = sqlite3.connect(
                tmp_path / "test.db", isolation_level=None, check_same_thread=False
            )
            writer.execute("BEGIN IMMEDIATE")
            release = threading.Timer(hold_s, writer.rollback)
            release.start()
            try:
                status, headers, body = login(url, name, password)
            finally:
                release.join()
                writer.close()
            assert status == expected, (hold_s, status, body)
            if status == 503:
                assert int(headers["Retry-After"]) >= 1 and body["code"] == "busy"
                assert "locked" not in str(body["detail"])  # no driver text, no path
        assert login(url, name, password)[0] == 200  # and once the writer is gone, it works
