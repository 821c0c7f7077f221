"""The 2D <-> 3D focus channel: post a region or a pixel, read the latest, long-poll for a newer."""

from __future__ import annotations

import threading
import time
from pathlib import Path

from fastapi.testclient import TestClient

from server.schemas.focus import FocusCreate
from server.services import focus as focus_service
from server.settings import Settings

from .conftest import Account, new_project, upload


def a_scan(client: TestClient, curator: Account, path: Path) -> int:
    project = new_project(client, curator)
    (scan,) = upload(client, curator, int(str(project["id"])), path)
    return int(str(scan["id"]))


def test_region_and_pixel_focus_round_trip(
    client: TestClient, curator: Account, annotator: Account, synthetic_ply: Path
) -> None:
    sid = a_scan(client, curator, synthetic_ply)
    url = f"/api/v1/scans/{sid}/focus"
    assert client.get(url, params={"kind": "region"}, headers=annotator.headers).status_code == 204
    region = {"kind": "region", "bbox": [10, 350, 20, 5], "source": "review"}  # wraps in azimuth
    r = client.post(url, json=region, headers=annotator.headers)
    assert r.status_code == 201, r.text
    first = r.json()
    assert first["bbox"] == [10, 350, 20, 5] and first["user"] == annotator.name
    pixel = {"kind": "pixel", "row": 12, "col": 3, "source": "viewer"}
    second = client.post(url, json=pixel, headers=annotator.headers).json()
    assert second["seq"] > first["seq"] and second["scan_id"] == sid
    got = client.get(url, params={"kind": "region"}, headers=annotator.headers).json()
    assert got == first  # the latest of each kind is kept apart
    got = client.get(
        url, params={"kind": "pixel", "after": first["seq"]}, headers=annotator.headers
    )
    assert got.json()["row"] == 12 and got.json()["source"] == "viewer"
    seen = client.get(
        url, params={"kind": "pixel", "after": second["seq"]}, headers=annotator.headers
    )
    assert seen.status_code == 204


def test_bad_focus_unknown_scan_and_no_token(
    client: TestClient, curator: Account, annotator: Account, synthetic_ply: Path
) -> None:
    sid = a_scan(client, curator, synthetic_ply)
    url = f"/api/v1/scans/{sid}/focus"
    for bad in (
        {"kind": "region"},
        {"kind": "region", "bbox": [5, 0, 5, 10]},
        {"kind": "pixel", "row": 1},
        {"kind": "pixel", "row": 1, "col": 2, "bbox": [0, 0, 1, 1]},
        {"kind": "pixel", "row": -1, "col": 2},
        {"kind": "pixel", "row": 1, "col": 2, "source": "elsewhere"},
    ):
        assert client.post(url, json=bad, headers=annotator.headers).status_code == 422, bad
    body = {"kind": "pixel", "row": 1, "col": 2}
    missing = client.post("/api/v1/scans/987654/focus", json=body, headers=annotator.headers)
    assert missing.status_code == 404
    gone = client.get("/api/v1/scans/987654/focus?kind=pixel", headers=annotator.headers)
    assert gone.status_code == 404
    assert client.post(url, json=body).status_code == 401
    assert client.get(url, params={"kind": "pixel"}).status_code == 401


def test_long_poll_returns_when_the_other_side_posts(
    client: TestClient,
    curator: Account,
    annotator: Account,
    synthetic_ply: Path,
    settings: Settings,
) -> None:
    sid = a_scan(client, curator, synthetic_ply)
    focus = FocusCreate(kind="pixel", row=7, col=9, source="viewer")

    def later() -> None:
        time.sleep(0.6)
        focus_service.post_focus(settings.data_dir, scan_id=sid, user="viewer", focus=focus)

    threading.Thread(target=later).start()
    t0 = time.monotonic()
    r = client.get(
        f"/api/v1/scans/{sid}/focus",
        params={"kind": "pixel", "wait": 10},
        headers=annotator.headers,
    )
    took = time.monotonic() - t0
    assert r.status_code == 200 and r.json()["col"] == 9
    assert 0.5 < took < 5, took


def test_sequence_numbers_never_repeat_across_concurrent_writers(tmp_path: Path) -> None:
    """Two writers (as two uvicorn workers would be) serialise on the lock file."""
    seqs: list[int] = []
    lock = threading.Lock()

    def writer(col: int) -> None:
        for _ in range(40):
            focus = FocusCreate(kind="pixel", row=1, col=col)
            row = focus_service.post_focus(tmp_path, scan_id=1, user="u", focus=focus)
            with lock:
                seqs.append(row.seq)

    threads = [threading.Thread(target=writer, args=(c,)) for c in (1, 2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(seqs) == list(range(1, 81))
    latest = focus_service.latest_focus(tmp_path, scan_id=1, kind="pixel")
    assert latest is not None and latest.seq == 80
