"""Presence on a scan: heartbeats of open annotate views, who else is there and painting."""

from __future__ import annotations

import json
import os
import time
from collections.abc import Iterator
from pathlib import Path

import fastapi.routing
import httpx
import pytest
from fastapi.testclient import TestClient

from server.app import create_app
from server.db import Role
from server.services import presence as presence_service
from server.settings import Settings

from .conftest import Account, ingested, live, make_account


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


def test_a_heartbeat_landing_after_its_views_leave_is_refused(
    client: TestClient, annotator: Account, curator: Account, synthetic_ply: Path
) -> None:
    """A heartbeat sent just before the view closed may reach the server after the DELETE: it
    must not bring the person back for 30 s. Another view of the same person still beats."""
    sid = int(ingested(client, curator, synthetic_ply)["id"])  # type: ignore[arg-type]
    url = f"/api/v1/scans/{sid}/presence"
    view = {"view": "tab-one-0123"}
    assert client.put(url, json=view, headers=annotator.headers).status_code == 200
    assert client.delete(url, params=view, headers=annotator.headers).status_code == 204
    r = client.put(url, json={"painted_s_ago": 0.1, **view}, headers=annotator.headers)
    assert r.status_code == 200
    assert client.get(url, headers=curator.headers).json() == []
    other = {"view": "tab-two-4567"}
    assert client.put(url, json=other, headers=annotator.headers).status_code == 200
    assert [p["user"] for p in client.get(url, headers=curator.headers).json()] == [annotator.name]
    storage = client.app.state.storage  # type: ignore[attr-defined]
    marker = storage.cache_path("left-tab-one-0123", f"presence-{sid}")
    os.utime(marker, (time.time() - 3600,) * 2)  # a marker long past any heartbeat in flight
    assert client.delete(url, params=other, headers=annotator.headers).status_code == 204
    assert not marker.exists()  # pruned by the next leave
    for bad in ("short", "has space in it", "x" * 65):
        r = client.delete(url, params={"view": bad}, headers=annotator.headers)
        assert r.status_code == 422
        r = client.put(url, json={"view": bad}, headers=annotator.headers)
        assert r.status_code == 422


def messages(r: httpx.Response) -> Iterator[tuple[str, object]]:
    """An open event stream's messages as they arrive: (event name, parsed data) for events,
    (":", text) for comments."""
    event = "message"
    for line in r.iter_lines():
        if line.startswith(":"):
            yield ":", line[1:].strip()
        elif line.startswith("event:"):
            event = line.split(":", 1)[1].strip()
        elif line.startswith("data:"):
            yield event, json.loads(line.split(":", 1)[1])


def next_presence(stream: Iterator[tuple[str, object]]) -> list[dict[str, object]]:
    """The next ``presence`` event's list (keep-alive comments skipped)."""
    for name, data in stream:
        if name == "presence":
            assert isinstance(data, list)
            return data
        assert name == ":", (name, data)
    raise AssertionError("the stream ended")


def open_fds() -> int:
    return len(os.listdir("/proc/self/fd"))


@pytest.mark.timeout(120)
def test_the_stream_tells_who_comes_paints_and_leaves(
    client: TestClient,
    settings: Settings,
    annotator: Account,
    curator: Account,
    synthetic_ply: Path,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Served by uvicorn (another app on the same database and data dir, as a second replica
    would be): the stream reads the heartbeats the first app writes."""
    monkeypatch.setattr(fastapi.routing, "_PING_INTERVAL", 0.3)  # 15 s in earnest
    sid = int(ingested(client, curator, synthetic_ply)["id"])  # type: ignore[arg-type]
    url = f"/api/v1/scans/{sid}/presence"
    assert client.put(url, json={}, headers=annotator.headers).status_code == 200
    assert client.put(url, json={}, headers=curator.headers).status_code == 200  # me: left out
    with live(create_app(settings)) as base:
        fds = open_fds()
        with httpx.stream("GET", f"{base}{url}/events", headers=curator.headers, timeout=10) as r:
            assert r.status_code == 200
            assert r.headers["content-type"].startswith("text/event-stream")
            stream = messages(r)
            (other,) = next_presence(stream)  # at once
            assert other["user"] == annotator.name and other["painting"] is False
            client.put(url, json={"painted_s_ago": 0.5}, headers=annotator.headers)
            (other,) = next_presence(stream)
            assert other["user_id"] == annotator.id and other["painting"] is True
            for _ in range(4):  # still painting, seen_s restarts: no event for that
                client.put(url, json={"painted_s_ago": 1.0}, headers=annotator.headers)
                time.sleep(0.1)
            assert next(stream) == (":", "ping")  # nothing new: only a keep-alive
            assert client.delete(url, headers=annotator.headers).status_code == 204
            assert next_presence(stream) == []
        token = f"?access_token={curator.token}"  # EventSource's way; the client hangs up each
        for _ in range(5):
            with httpx.stream("GET", f"{base}{url}/events{token}", timeout=10) as r:
                assert next_presence(messages(r)) == []
        time.sleep(0.5)
        assert open_fds() <= fds  # the server closed the hung-up streams' sockets
    # and live() saw uvicorn stop: no stream outlived its client


def test_the_stream_needs_a_member_and_a_scan(
    client: TestClient, curator: Account, synthetic_ply: Path
) -> None:
    sid = int(ingested(client, curator, synthetic_ply)["id"])  # type: ignore[arg-type]
    state = client.app.state  # type: ignore[attr-defined]
    outsider = make_account(state.db, state.settings, Role.annotator)  # of no project
    url = f"/api/v1/scans/{sid}/presence/events"
    assert client.get(url).status_code == 401
    assert client.get(f"{url}?access_token=slt_not_a_token").status_code == 401
    r = client.get(url, headers=outsider.headers)
    assert r.status_code == 404 and r.json()["detail"] == f"scan {sid} does not exist"
    r = client.get(f"{url}?access_token={outsider.token}")
    assert r.status_code == 404
    r = client.get("/api/v1/scans/987654/presence/events", headers=curator.headers)
    assert r.status_code == 404 and r.json()["code"] == "not_found"
