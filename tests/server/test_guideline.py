"""The per-project annotation guideline: Markdown, read by every role, written by curators."""

from __future__ import annotations

from fastapi.testclient import TestClient

from server.schemas.projects import MAX_GUIDELINE_CHARS

from .conftest import Account, new_project


def test_guideline_round_trip(client: TestClient, curator: Account, annotator: Account) -> None:
    project = new_project(client, curator)
    url = f"/api/v1/projects/{project['id']}/guideline"
    empty = client.get(url, headers=annotator.headers)
    assert empty.status_code == 200 and empty.json() == {"markdown": "", "updated_at": None}
    text = "# Mangroves\n\nPaint prop roots as **Trunk**. Ünïcode is kept.\n"
    assert client.put(url, json={"markdown": text}, headers=annotator.headers).status_code == 403
    put = client.put(url, json={"markdown": text}, headers=curator.headers)
    assert put.status_code == 200 and put.json()["markdown"] == text
    got = client.get(url, headers=annotator.headers).json()
    assert got["markdown"] == text and got["updated_at"] == put.json()["updated_at"] is not None
    assert client.get(f"/api/v1/projects/{project['id']}", headers=annotator.headers).is_success


def test_guideline_limits(client: TestClient, curator: Account) -> None:
    project = new_project(client, curator)
    url = f"/api/v1/projects/{project['id']}/guideline"
    too_long = client.put(
        url, json={"markdown": "x" * (MAX_GUIDELINE_CHARS + 1)}, headers=curator.headers
    )
    assert too_long.status_code in (413, 422), too_long.text
    assert client.put(url, json={}, headers=curator.headers).status_code == 422
    assert client.put(url, json={"markdown": 3}, headers=curator.headers).status_code == 422
    unknown = client.get("/api/v1/projects/987654/guideline", headers=curator.headers)
    assert unknown.status_code == 404
    assert client.get(url, headers=curator.headers).json()["markdown"] == ""
