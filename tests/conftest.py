"""Shared fixtures: the real data folder, service availability (PostgreSQL, Redis)."""

from __future__ import annotations

import os
import socket
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"
REQUIRE_SERVICES = os.environ.get("SPHERELABEL_REQUIRE_SERVICES") == "1"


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


@pytest.fixture(scope="session")
def riegl_laz() -> Path:
    return shared_file("tls/rtls_riegl_vz400i_single_scan.laz")
