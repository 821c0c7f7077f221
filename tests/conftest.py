"""Shared fixtures: the real data folder, service availability (PostgreSQL, Redis), scratch
databases on either backend, a queued job run as a worker runs it, a quick member checkpoint."""

from __future__ import annotations

import os
import secrets
import socket
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pytest

if TYPE_CHECKING:
    from server.settings import Settings

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"
REQUIRE_SERVICES = os.environ.get("SPHERELABEL_REQUIRE_SERVICES") == "1"
PG_ADMIN_URL = "postgresql://postgres@127.0.0.1:5432/test"


def shared_file(relative: str) -> Path:
    """A file of ../shared/data, or skip the test saying which file is missing."""
    path = SHARED_DATA / relative
    if not path.is_file():
        pytest.skip(f"real data file missing: {path}")
    return path


def service_answers(host: str, port: int) -> bool:
    try:
        with socket.create_connection((host, port), timeout=1.0):
            return True
    except OSError:
        return False


def need_service(name: str, port: int) -> None:
    """Skip without the service, except on CI (SPHERELABEL_REQUIRE_SERVICES=1) where it must run."""
    if service_answers("127.0.0.1", port):
        return
    if REQUIRE_SERVICES:
        pytest.fail(f"{name} at 127.0.0.1:{port} does not answer (required on CI)")
    pytest.skip(f"{name} at 127.0.0.1:{port} does not answer")


@contextmanager
def fresh_database(kind: str, folder: Path, *, prefix: str = "sl_test") -> Iterator[str]:
    """The SQLAlchemy URL of a new, empty database: ``kind`` "sqlite" is a file in ``folder``,
    "postgresql" a uniquely named ``<prefix>_<hex>`` database on 127.0.0.1:5432 (skipped when it
    does not answer, except on CI), dropped afterwards."""
    if kind == "sqlite":
        yield f"sqlite:///{folder / 'test.db'}"
        return
    if kind != "postgresql":
        raise ValueError(f"unknown database kind {kind!r}")
    need_service("PostgreSQL", 5432)
    import psycopg

    name = f"{prefix}_{secrets.token_hex(6)}"
    with psycopg.connect(PG_ADMIN_URL, autocommit=True) as conn:
        conn.execute(f'CREATE DATABASE "{name}"')
    try:
        yield f"postgresql+psycopg://postgres@127.0.0.1:5432/{name}"
    finally:
        with psycopg.connect(PG_ADMIN_URL, autocommit=True) as conn:
            conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


@pytest.fixture(scope="session")
def riegl_laz() -> Path:
    return shared_file("tls/rtls_riegl_vz400i_single_scan.laz")


def run_as_worker(settings: Settings, job_id: int) -> None:
    """Run queued job ``job_id`` as a worker does (its own database connections and queue handle,
    the job runtime of ``workers.jobrun``), in this process; a job not queued is left alone."""
    from workers.config import WorkerConfig
    from workers.context import WorkerContext
    from workers.dispatch import run_job

    ctx = WorkerContext(settings, WorkerConfig(_env_file=None, device="cpu", threads=1))
    try:
        run_job(ctx, job_id)
    finally:
        ctx.close()


def member_checkpoint(
    path: Path,
    *,
    half: bool = False,
    stack: str = "IRZ",
    grid: dict[str, Any] | None = None,
    class_schema: Any = None,
) -> Path:
    """An untrained ``unet_tiny`` member checkpoint (no training: quick) on ``stack`` for
    ``class_schema`` (default Mangrove3D) on ``grid`` (default the tests' 1° grid), seed 0."""
    import torch

    from models.checkpoint import CheckpointMeta, save_checkpoint
    from models.inputs import InputSpec
    from models.members import MemberConfig, build_member
    from spherelabel.projection import GridParams
    from spherelabel.schemas import load_schema
    from spherelabel.stacks import resolve

    schema = class_schema or load_schema("mangrove3d")
    resolved = resolve(stack)
    channels = list(resolved.channels)
    torch.manual_seed(0)
    config = MemberConfig(
        name="unet_tiny",
        in_channels=len(channels),
        num_classes=schema.num_classes,
        fusion="early" if len(channels) == 3 else "multi",
    )
    meta = CheckpointMeta(
        member=config,
        inputs=InputSpec(
            stack=resolved.name, channels=channels, groups=list(resolved.groups),
            mean=[0.0] * len(channels), std=[1.0] * len(channels),
        ),
        class_schema=schema,
        grid=GridParams.model_validate(grid or {"step_v_deg": 1.0, "step_h_deg": 1.0}).model_dump(),
        metrics={"best_epoch": 2, "val": {"miou_no_void": 0.5}},
        train={"seed": 0},
    )  # fmt: skip
    return save_checkpoint(path, build_member(config).eval(), meta, half=half)
