"""``GET /health`` checks the database and the job queue separately: 200 only when both answer,
503 naming the one that does not (no token needed, no path or password in the answer)."""

from __future__ import annotations

import socket
from pathlib import Path

from fastapi.testclient import TestClient

from server.app import create_app
from tests.conftest import need_service

from .conftest import app_settings


def _dead_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_health_is_ok_when_database_and_queue_answer(client: TestClient) -> None:
    r = client.get("/api/v1/health")
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["status"] == "ok" and body["failed"] == [] and body["revision"]
    assert body["checks"]["database"]["ok"] is True and body["checks"]["queue"]["ok"] is True
    assert body["queue"] == "sqlite"


def _health(tmp_path: Path, **overrides: object) -> tuple[int, dict[str, object]]:
    settings = app_settings(f"sqlite:///{tmp_path / 'test.db'}", tmp_path).model_copy(
        update=overrides
    )
    with TestClient(create_app(settings)) as c:
        r = c.get("/api/v1/health")
        return r.status_code, r.json()


def test_a_dead_queue_is_503_naming_the_queue(tmp_path: Path) -> None:
    status, body = _health(tmp_path, queue_url=f"redis://127.0.0.1:{_dead_port()}/0")
    assert status == 503 and body["status"] == "unavailable" and body["failed"] == ["queue"]
    checks = body["checks"]
    assert checks["database"]["ok"] is True  # type: ignore[index]
    assert checks["queue"]["ok"] is False and "ConnectionError" in checks["queue"]["detail"]  # type: ignore[index]


def test_a_dead_database_is_503_naming_the_database(tmp_path: Path) -> None:
    url = f"postgresql+psycopg://nobody:secret@127.0.0.1:{_dead_port()}/none"
    status, body = _health(tmp_path, database_url=url, migrate_on_start=False)
    assert status == 503 and body["failed"] == ["database"] and body["revision"] is None
    assert "secret" not in str(body)


def test_redis_queue_answers(tmp_path: Path) -> None:
    need_service("Redis", 6379)
    status, body = _health(tmp_path, queue_url="redis://127.0.0.1:6379/0")
    assert status == 200 and body["queue"] == "redis", body
