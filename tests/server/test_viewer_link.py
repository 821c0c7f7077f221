"""The 3D viewer linked to a real server (uvicorn in a thread, sharing the test app's database and
data dir as a second worker would): a canvas region posted to the server is highlighted in the
viser scene; a point picked in the viewer comes back as the scan's pixel focus."""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from server.app import create_app
from server.settings import Settings
from spherelabel.viewer.app import HIGHLIGHT_RGB, ViewerApp, region_points
from spherelabel.viewer.link import FocusLink
from spherelabel.viewer.source import ViewerScan

from ..spherelabel.test_viewer import MemorySource
from .conftest import Account, new_project, upload

viser = pytest.importorskip("viser")
uvicorn = pytest.importorskip("uvicorn")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def live_url(settings: Settings) -> Iterator[str]:
    port = free_port()
    config = uvicorn.Config(create_app(settings), host="127.0.0.1", port=port, log_level="warning")
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 30
    while not server.started:
        assert time.monotonic() < deadline, "uvicorn did not start"
        time.sleep(0.05)
    yield f"http://127.0.0.1:{port}"
    server.should_exit = True
    thread.join(15)


def until(check: Callable[[], Any], timeout: float = 15.0) -> Any:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = check()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError("condition not met in time")


class NamedSource(MemorySource):
    def __init__(self, name: str) -> None:
        super().__init__(20_000)
        self.name = name

    def scans(self) -> list[str]:
        return [self.name]

    def load(self, name: str) -> ViewerScan:
        view = super().load(name)
        view.name = name
        return view


def test_viewer_follows_canvas_regions_and_posts_picks(
    client: TestClient,
    curator: Account,
    annotator: Account,
    synthetic_ply: Path,
    live_url: str,
) -> None:
    project = new_project(client, curator)
    (scan,) = upload(client, curator, int(str(project["id"])), synthetic_ply)
    sid, name = int(str(scan["id"])), str(scan["name"])
    source = NamedSource(name)
    srv = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    app = ViewerApp(source, server=srv, max_points=50_000)
    link = FocusLink(app, live_url, annotator.token, {name: sid}, wait_s=2.0).start()
    try:
        assert app.highlight is None
        bbox = [20, 170, 40, 10]  # crosses azimuth 0
        r = client.post(
            f"/api/v1/scans/{sid}/focus",
            json={"kind": "region", "bbox": bbox, "source": "canvas"},
            headers=annotator.headers,
        )
        assert r.status_code == 201, r.text
        until(lambda: link.applied)
        expected = region_points(source.proj.pixel, bbox=(20, 170, 40, 10))
        assert len(expected) > 0 and app.highlight is not None
        assert len(app.highlight.points) == len(expected)
        assert np.all(app.highlight.colors == HIGHLIGHT_RGB)
        assert np.allclose(app.highlight.points, source.xyz[expected], atol=0.05)
        assert link.text.value.startswith("canvas region [20, 170, 40, 10]")
        # viewer -> canvas: a click ray from above onto a displayed point
        target = int(app.shown[77])
        origin = source.xyz[target] + np.array([0.0, 0.0, 30.0], np.float32)
        pick = app.pick(tuple(origin), (0.0, 0.0, -1.0))
        assert pick is not None and pick.row >= 0

        def pixel() -> Any:
            got = client.get(
                f"/api/v1/scans/{sid}/focus", params={"kind": "pixel"}, headers=annotator.headers
            )
            return got.json() if got.status_code == 200 else None

        row = until(pixel)
        assert (row["row"], row["col"], row["source"]) == (pick.row, pick.col, "viewer")
        assert row["user"] == annotator.name
    finally:
        link.stop()
        app.close()
