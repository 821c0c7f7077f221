"""Presence on a scan: heartbeats of open annotate views, who else is there and painting."""

from __future__ import annotations

import time
from pathlib import Path

from fastapi.testclient import TestClient

from server.services import presence as presence_service

from .conftest import Account, ingested


def test_who_has_the_scan_open_and_who_paints(
    client: TestClient, annotator: Account, curator: Account, synthetic_ply: Path
) -> None:
    sid = int(ingested(client, curator, synthetic_ply)["id"])  # type: ignore[arg-type]
    url = f"/api/v1/scans/{sid}/presence"
    r = client.put(url, json={"painted_s_ago": 2.0}, headers=annotator.headers)
    assert r.status_code == 200 and r.json() == []  # nobody else yet
    r = client.put(url, json={}, headers=curator.headers)
    assert r.status_code == 200
    (other,) = r.json()
    assert other["user"] == annotator.name and other["painting"] is True
    r = client.put(url, json={"painted_s_ago": 600}, headers=annotator.headers)
    (other,) = r.json()
    assert other["user"] == curator.name and other["painting"] is False
    names = [p["user"] for p in client.get(url, headers=annotator.headers).json()]
    assert sorted(names) == sorted([annotator.name, curator.name])
    storage = client.app.state.storage  # type: ignore[attr-defined]
    assert presence_service.present(storage, scan_id=sid, now=time.time() + 60) == []  # stale
    assert client.delete(url, headers=annotator.headers).status_code == 204
    assert [p["user"] for p in client.get(url, headers=curator.headers).json()] == [curator.name]
    assert client.put(url, json={"painted_s_ago": -1}, headers=curator.headers).status_code == 422
    assert client.put(url, json={"x": 1}, headers=curator.headers).status_code == 422
    r = client.get("/api/v1/scans/987654/presence", headers=curator.headers)
    assert r.status_code == 404
