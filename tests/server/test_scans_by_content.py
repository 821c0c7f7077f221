"""``GET /projects/{id}/scans?source_sha256=``: does the project hold a file of this content."""

from __future__ import annotations

import hashlib
from pathlib import Path

from fastapi.testclient import TestClient

from .conftest import Account, new_project, upload


def test_scans_are_found_by_the_content_of_their_file(
    client: TestClient, curator: Account, synthetic_ply: Path
) -> None:
    project = new_project(client, curator)
    pid = int(project["id"])  # type: ignore[call-overload]
    (scan,) = upload(client, curator, pid, synthetic_ply)
    sha = hashlib.sha256(synthetic_ply.read_bytes()).hexdigest()
    url = f"/api/v1/projects/{pid}/scans"
    found = client.get(url, params={"source_sha256": sha}, headers=curator.headers)
    assert found.status_code == 200
    assert [s["id"] for s in found.json()] == [scan["id"]]
    other = client.get(url, params={"source_sha256": "0" * 64}, headers=curator.headers)
    assert other.status_code == 200 and other.json() == []
    elsewhere = new_project(client, curator)  # the same content in another project: not there
    r = client.get(
        f"/api/v1/projects/{elsewhere['id']}/scans",
        params={"source_sha256": sha},
        headers=curator.headers,
    )
    assert r.json() == []


def test_a_malformed_hash_is_422(client: TestClient, curator: Account) -> None:
    project = new_project(client, curator)
    r = client.get(
        f"/api/v1/projects/{project['id']}/scans",
        params={"source_sha256": "ABC"},
        headers=curator.headers,
    )
    assert r.status_code == 422 and "source_sha256" in r.text
