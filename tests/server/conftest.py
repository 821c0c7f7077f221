"""Server fixtures: one app per database backend (SQLite file, PostgreSQL scratch database).

Each backend gets a fresh data dir and database for the test session: on PostgreSQL a uniquely
named ``sl_test_<hex>`` database, dropped at the end. Tests create their own uniquely named users,
projects and scans, so they share the app without seeing each other's rows.
"""

from __future__ import annotations

import secrets
import socket
import threading
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import uvicorn
from fastapi import FastAPI
from fastapi.testclient import TestClient

from server.app import create_app
from server.db import Role
from server.db.session import Database
from server.services import users as users_service
from server.settings import Settings
from spherelabel.scan import Scan
from tests.conftest import fresh_database, run_as_worker

TEST_GRID = {"step_v_deg": 1.0, "step_h_deg": 1.0}  # 135 x 360: fast ingest
TEST_FEATURES = {"radius": 0.5, "max_neighbors": 20}
TEST_STACKS = ["IRZ", "N3", "CAP"]  # no PCA/MNF/ICA fits: quick ingest


def unique(prefix: str) -> str:
    return f"{prefix}-{uuid.uuid4().hex[:10]}"


def app_settings(database_url: str, folder: Path) -> Settings:
    (folder / "imports").mkdir(exist_ok=True)
    return Settings(
        _env_file=None,  # type: ignore[call-arg]
        data_dir=folder / "data",
        database_url=database_url,
        import_dir=folder / "imports",
        secret_key="test-secret-key",
        max_upload_bytes=20 * 2**20,
        sse_poll_s=0.05,
    )


BACKENDS = ["sqlite", "postgresql"]


@pytest.fixture(scope="session", params=BACKENDS)
def database_url(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[str]:
    with fresh_database(request.param, tmp_path_factory.mktemp(request.param)) as url:
        yield url


@pytest.fixture(scope="session")
def settings(database_url: str, tmp_path_factory: pytest.TempPathFactory) -> Settings:
    return app_settings(database_url, tmp_path_factory.mktemp("app"))


@pytest.fixture(scope="session")
def client(settings: Settings) -> Iterator[TestClient]:
    with TestClient(create_app(settings)) as c:
        yield c


@pytest.fixture(scope="session")
def database(client: TestClient) -> Database:
    db: Database = client.app.state.db  # type: ignore[attr-defined]
    return db


@dataclass
class Account:
    id: int
    name: str
    role: Role
    password: str
    token: str

    @property
    def headers(self) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.token}"}


def make_account(database: Database, settings: Settings, role: Role) -> Account:
    password = secrets.token_urlsafe(12)
    with database.session_factory() as session:
        user = users_service.create_user(
            session, name=unique(role.value), role=role, password=password
        )
        token, _ = users_service.create_api_token(
            session, settings, user=user, name="tests", expires_days=None
        )
        return Account(user.id, user.name, role, password, token)


TEAMS: dict[int, list[Account]] = {}
"""Per app (``id(client.app)``): the session's standard accounts. ``new_project`` makes them
members of every project it creates (one team sharing the server); the membership tests make
projects without them and their own outsiders."""


@pytest.fixture(scope="session")
def accounts(client: TestClient, database: Database, settings: Settings) -> dict[Role, Account]:
    made = {role: make_account(database, settings, role) for role in Role}
    TEAMS[id(client.app)] = list(made.values())
    return made


@pytest.fixture(scope="session")
def admin(accounts: dict[Role, Account]) -> Account:
    return accounts[Role.admin]


@pytest.fixture(scope="session")
def curator(accounts: dict[Role, Account]) -> Account:
    return accounts[Role.curator]


@pytest.fixture(scope="session")
def annotator(accounts: dict[Role, Account]) -> Account:
    return accounts[Role.annotator]


def toy_scan(step_deg: float = 0.5, seed: int = 0) -> Scan:
    """A labelled toy scene seen from the origin: ground (1), a stem (2), a canopy shell (3).

    One beam per ``step_deg`` cell of zenith 45–180°, so a 1° grid has about one point per pixel.
    """
    rng = np.random.default_rng(seed)
    theta, phi = np.meshgrid(
        np.radians(np.arange(45.0, 180.0, step_deg) + step_deg / 2),
        np.radians(np.arange(0.0, 360.0, step_deg) + step_deg / 2),
        indexing="ij",
    )
    d = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], -1)
    d = d.reshape(-1, 3)
    r = np.full(len(d), np.nan)
    labels = np.zeros(len(d), dtype=np.uint8)
    down = d[:, 2] < -0.05
    r[down] = -1.5 / d[down, 2]
    labels[down] = 1
    az = np.degrees(np.arctan2(d[:, 1], d[:, 0])) % 360
    stem = (az > 30) & (az < 40) & (d[:, 2] > -0.4)
    r[stem], labels[stem] = 3.0, 2
    up = (d[:, 2] >= -0.05) & ~stem
    r[up], labels[up] = 8.0, 3
    keep = np.isfinite(r) & (r < 30) & (rng.random(len(d)) > 0.02)
    xyz = (d * (r + rng.normal(0, 0.005, len(d)))[:, None])[keep].astype(np.float32)
    intensity = (
        1000 + 500 * labels[keep].astype(np.float32) + rng.normal(0, 50, keep.sum())
    ).astype(np.float32)
    return Scan(xyz=xyz, intensity=intensity, labels=labels[keep], name="toy", schema="mangrove3d")


@pytest.fixture(scope="session")
def synthetic_ply(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small labelled toy scan (~120 k points) as PLY."""
    from spherelabel.io import write_scan

    path = tmp_path_factory.mktemp("scans") / "plot.ply"
    write_scan(toy_scan(), path)
    return path


def add_member(
    client: TestClient, curator: Account, project_id: int, member: Account, role: str | None = None
) -> None:
    """Make ``member`` a member of the project (default role: their global one, admins as
    curators)."""
    role = role or ("annotator" if member.role is Role.annotator else "curator")
    r = client.post(
        f"/api/v1/projects/{project_id}/members",
        json={"user": member.name, "role": role},
        headers=curator.headers,
    )
    assert r.status_code == 200, r.text


def new_project(
    client: TestClient, curator: Account, *, team: bool = True, **extra: object
) -> dict[str, object]:
    """A project made by ``curator`` (its curator member); with ``team`` the session's standard
    accounts are members too."""
    body = {
        "name": unique("proj"),
        "grid": TEST_GRID,
        "features": TEST_FEATURES,
        "stacks": TEST_STACKS,
        **extra,
    }
    r = client.post("/api/v1/projects", json=body, headers=curator.headers)
    assert r.status_code == 201, r.text
    project = dict(r.json())
    for member in TEAMS.get(id(client.app), []) if team else []:
        if member.id != curator.id and member.role is not Role.admin:
            add_member(client, curator, int(project["id"]), member)
    return project


def upload(
    client: TestClient, curator: Account, project_id: int, path: Path, name: str | None = None
) -> list[dict[str, object]]:
    params = {"filename": path.name, **({"name": name} if name else {})}
    r = client.post(
        f"/api/v1/projects/{project_id}/scans",
        params=params,
        content=path.read_bytes(),
        headers={**curator.headers, "Content-Type": "application/octet-stream"},
    )
    assert r.status_code == 201, r.text
    return list(r.json())


def ingested(client: TestClient, curator: Account, path: Path) -> dict[str, object]:
    """A new project with one scan, ingested in-process; the scan's detail."""
    project = new_project(client, curator)
    (scan,) = upload(client, curator, int(project["id"]), path)  # type: ignore[arg-type]
    run_as_worker(client.app.state.settings, int(scan["ingest_job_id"]))  # type: ignore[attr-defined,arg-type]
    detail = client.get(f"/api/v1/scans/{scan['id']}", headers=curator.headers).json()
    assert detail["status"] == "ready", detail["error"]
    return dict(detail)


@contextmanager
def live(app: FastAPI) -> Iterator[str]:
    """``app`` served by uvicorn in a thread of this process; its base URL."""
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    server = uvicorn.Server(uvicorn.Config(app, log_level="warning", lifespan="on"))
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    deadline = time.monotonic() + 30
    while not server.started:
        assert thread.is_alive() and time.monotonic() < deadline, "uvicorn did not start"
        time.sleep(0.02)
    try:
        yield f"http://127.0.0.1:{sock.getsockname()[1]}"
    finally:
        server.should_exit = True
        thread.join(10)
        sock.close()
    # uvicorn waits for the requests it runs: one that outlived its client (a stream) shows here
    assert not thread.is_alive(), "uvicorn did not stop within 10 s: a request is still running"
