"""Reading a scan's labels back through the API, for the label tests."""

from __future__ import annotations

import io

import numpy as np
from fastapi.testclient import TestClient
from PIL import Image

from .conftest import Account


def read_png(data: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(data)))


def current(client: TestClient, who: Account, sid: int) -> tuple[np.ndarray, int]:
    """(H, W) uint8 current mask of scan ``sid`` and its version."""
    r = client.get(f"/api/v1/scans/{sid}/labels", headers=who.headers)
    assert r.status_code == 200
    return read_png(r.content), int(r.headers["x-label-version"])


def verified_now(client: TestClient, who: Account, sid: int) -> np.ndarray:
    """(H, W) bool current verified pixels of scan ``sid``."""
    url = f"/api/v1/scans/{sid}/labels/verified.png"
    return read_png(client.get(url, headers=who.headers).content) > 0
