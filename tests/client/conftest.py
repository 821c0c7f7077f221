"""A real server for the client: the app under uvicorn in a thread of the test process (real
sockets, streamed bodies, server-sent events), one per database backend (SQLite file, PostgreSQL
scratch database), with a curator's API token. Jobs are run in-process by the worker's own code
where a test needs one finished (no consumer runs)."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from fastapi import FastAPI

from client import Client, RetryPolicy
from server.app import create_app
from server.db import Role
from server.services import users as users_service
from server.settings import Settings
from tests.conftest import fresh_database, run_as_worker
from tests.server.conftest import (
    BACKENDS,
    TEST_FEATURES,
    TEST_GRID,
    TEST_STACKS,
    app_settings,
    live,
    toy_scan,
    unique,
)

FAST = RetryPolicy(attempts=3, backoff_s=0.05, max_wait_s=5.0)
"""Retries of the tests' clients: quick, so a wrong URL fails in well under a second."""


@dataclass
class Live:
    """A running server: its URL, app (for in-process jobs), settings and a curator's token."""

    url: str
    app: FastAPI
    settings: Settings
    token: str
    user: str

    def client(self, **kwargs: object) -> Client:
        return Client(self.url, self.token, policy=FAST, **kwargs)  # type: ignore[arg-type]

    def project(self) -> int:
        """A new project of the curator (coarse grid: quick ingest); its id."""
        with self.client() as api:
            body = {"name": unique("client"), "grid": TEST_GRID, "features": TEST_FEATURES,
                    "stacks": TEST_STACKS}  # fmt: skip
            return api.create_project(body).id

    def run_job(self, job_id: int) -> None:
        """Run a queued job as a worker would (in this process)."""
        run_as_worker(self.settings, job_id)


@pytest.fixture(scope="session", params=BACKENDS)
def server(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[Live]:
    folder = tmp_path_factory.mktemp(f"client-{request.param}")
    with fresh_database(str(request.param), folder) as url:
        settings = app_settings(url, folder).model_copy(update={"max_upload_bytes": 256 * 2**20})
        app = create_app(settings)
        with live(app) as base:
            with app.state.db.session_factory() as session:
                user = users_service.create_user(
                    session, name=unique("curator"), role=Role.curator, password="a long password"
                )
                token, _ = users_service.create_api_token(
                    session, settings, user=user, name="tests", expires_days=None
                )
                name = user.name
            yield Live(base, app, settings, token, name)


@pytest.fixture(scope="session")
def scan_files(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    """Three small labelled toy scans as PLY (different content), and nothing else."""
    from spherelabel.io import write_scan

    folder = tmp_path_factory.mktemp("campaign")
    return [write_scan(toy_scan(step_deg=1.0, seed=k), folder / f"plot{k}.ply") for k in range(3)]


@pytest.fixture(autouse=True)
def own_credentials(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """Every test has its own credentials file and no server or token from the environment."""
    path = tmp_path / "credentials.json"
    monkeypatch.setenv("SPHERELABEL_CREDENTIALS", str(path))
    monkeypatch.delenv("SPHERELABEL_SERVER", raising=False)
    monkeypatch.delenv("SPHERELABEL_TOKEN", raising=False)
    return path
