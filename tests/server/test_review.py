"""The review queue: add, list sorted by score with filters, claim once, resolve, assign; models."""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
from fastapi.testclient import TestClient

from server.db import Role
from server.services import models as models_service
from server.services import predictions as predictions_service
from tests.conftest import run_as_worker

from .conftest import Account, add_member, make_account, new_project, upload


def ready_scan(client: TestClient, curator: Account, path: Path) -> dict[str, object]:
    project = new_project(client, curator)
    (scan,) = upload(client, curator, int(project["id"]), path)
    run_as_worker(client.app.state.settings, int(scan["ingest_job_id"]))  # type: ignore[attr-defined,arg-type]
    return dict(client.get(f"/api/v1/scans/{scan['id']}", headers=curator.headers).json())


def add(client: TestClient, curator: Account, scan_id: int, scores: list[float]) -> list[dict]:
    items = [
        {"region": {"row0": 10 * k, "col0": 0, "row1": 10 * k + 10, "col1": 32}, "score": s}
        for k, s in enumerate(scores)
    ]
    r = client.post(
        "/api/v1/review", json={"scan_id": scan_id, "items": items}, headers=curator.headers
    )
    assert r.status_code == 201, r.text
    return list(r.json())


def test_queue_sorted_filtered_claimed_once(
    client: TestClient,
    curator: Account,
    annotator: Account,
    synthetic_ply: Path,
    database: object,
    settings: object,
) -> None:
    scan = ready_scan(client, curator, synthetic_ply)
    sid = int(scan["id"])  # type: ignore[arg-type]
    made = add(client, curator, sid, [0.2, 0.9, 0.5])
    q = client.get("/api/v1/review", params={"scan_id": sid}, headers=annotator.headers).json()
    assert [i["score"] for i in q] == [0.9, 0.5, 0.2]
    q = client.get(
        "/api/v1/review",
        params={"scan_id": sid, "sort": "score", "min_score": 0.3},
        headers=annotator.headers,
    ).json()
    assert [i["score"] for i in q] == [0.5, 0.9]
    top = made[1]["id"]
    other = make_account(database, settings, Role.annotator)  # type: ignore[arg-type]
    add_member(client, curator, int(scan["project_id"]), other)  # type: ignore[arg-type]
    codes: list[int] = []

    def claim(who: Account) -> None:
        codes.append(client.post(f"/api/v1/review/{top}/claim", headers=who.headers).status_code)

    ts = [threading.Thread(target=claim, args=(w,)) for w in (annotator, other, annotator, other)]
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    assert codes.count(409) >= 2 and set(codes) <= {200, 409}
    holder = client.get(f"/api/v1/review/{top}", headers=annotator.headers).json()
    assert holder["status"] == "claimed"
    winner, loser = (
        (annotator, other) if holder["assignee_id"] == annotator.id else (other, annotator)
    )
    r = client.post(
        f"/api/v1/review/{top}/resolve", json={"resolution": "skipped"}, headers=loser.headers
    )
    assert r.status_code == 403
    r = client.post(
        f"/api/v1/review/{top}/resolve", json={"resolution": "skipped"}, headers=winner.headers
    )
    assert r.status_code == 200 and r.json()["status"] == "resolved"
    again = client.post(f"/api/v1/review/{top}/claim", headers=winner.headers)
    assert again.status_code == 409
    mine = client.get(
        "/api/v1/review", params={"mine": True, "scan_id": sid}, headers=winner.headers
    )
    assert [i["id"] for i in mine.json()] == [top]


def test_assign_release_and_resolve_with_pseudo_label(
    client: TestClient,
    curator: Account,
    annotator: Account,
    synthetic_ply: Path,
    database: object,
    settings: object,
) -> None:
    scan = ready_scan(client, curator, synthetic_ply)
    sid, pid = int(scan["id"]), int(scan["project_id"])  # type: ignore[arg-type]
    h, w = int(scan["height"]), int(scan["width"])  # type: ignore[arg-type]
    state = client.app.state  # type: ignore[attr-defined]
    with state.db.session_factory() as s:
        mv = models_service.register_model_version(s, project_id=pid, members=[{"name": "m"}])
        predictions_service.record_prediction(
            s,
            state.storage,
            scan_id=sid,
            model_version_id=mv.id,
            maps={
                "pseudo_label": np.full((h, w), 4, np.uint8),
                "mutual_info": np.zeros((h, w), np.float32),
            },
        )
    (item,) = add(client, curator, sid, [0.7])
    other = make_account(database, settings, Role.annotator)  # type: ignore[arg-type]
    r = client.post(
        f"/api/v1/review/{item['id']}/assign", json={"user_id": other.id}, headers=annotator.headers
    )
    assert r.status_code == 403
    r = client.post(
        f"/api/v1/review/{item['id']}/assign", json={"user_id": other.id}, headers=curator.headers
    )
    assert r.status_code == 422 and r.json()["code"] == "not_a_member"  # members only
    add_member(client, curator, int(scan["project_id"]), other)  # type: ignore[arg-type]
    r = client.post(
        f"/api/v1/review/{item['id']}/assign", json={"user_id": other.id}, headers=curator.headers
    )
    assert r.json()["assignee_id"] == other.id and r.json()["status"] == "open"
    assert (
        client.post(f"/api/v1/review/{item['id']}/claim", headers=annotator.headers).status_code
        == 409
    )
    assert (
        client.post(f"/api/v1/review/{item['id']}/claim", headers=other.headers).status_code == 200
    )
    rel = client.post(f"/api/v1/review/{item['id']}/release", headers=other.headers)
    assert rel.json()["status"] == "open"
    client.post(f"/api/v1/review/{item['id']}/claim", headers=other.headers)
    body = {"resolution": "accepted", "accept_pseudo": True}
    r = client.post(f"/api/v1/review/{item['id']}/resolve", json=body, headers=other.headers)
    assert r.status_code == 428
    head = client.get(f"/api/v1/scans/{sid}/labels", headers=other.headers).headers["etag"]
    r = client.post(
        f"/api/v1/review/{item['id']}/resolve",
        json=body,
        headers={**other.headers, "If-Match": head},
    )
    assert r.status_code == 200, r.text
    version = r.json()["label_version"]
    row = client.get(f"/api/v1/scans/{sid}/labels/versions/{version}", headers=other.headers).json()
    assert row["source"] == "pseudo" and row["class_counts"].get("4", 0) > 0


def test_model_versions_promote_retire(
    client: TestClient, curator: Account, annotator: Account
) -> None:
    project = new_project(client, curator)
    pid = int(project["id"])  # type: ignore[arg-type]
    state = client.app.state  # type: ignore[attr-defined]
    with state.db.session_factory() as s:
        a = models_service.register_model_version(
            s, project_id=pid, members=[{"name": "a"}], metrics={"miou": 0.7}
        )
        b = models_service.register_model_version(
            s, project_id=pid, members=[{"name": "b"}], metrics={"miou": 0.75}
        )
    assert (a.version, b.version) == (1, 2)
    listed = client.get(f"/api/v1/projects/{pid}/models", headers=annotator.headers).json()
    assert [m["version"] for m in listed] == [2, 1] and listed[0]["metrics"]["miou"] == 0.75
    assert (
        client.post(f"/api/v1/models/{a.id}/promote", headers=annotator.headers).status_code == 403
    )
    assert (
        client.post(f"/api/v1/models/{a.id}/promote", headers=curator.headers).json()["status"]
        == "active"
    )
    r = client.post(f"/api/v1/models/{b.id}/promote", headers=curator.headers)
    assert r.json()["status"] == "active"
    assert (
        client.get(f"/api/v1/models/{a.id}", headers=annotator.headers).json()["status"]
        == "retired"
    )
    active = client.get(
        f"/api/v1/projects/{pid}/models", params={"status": "active"}, headers=annotator.headers
    )
    assert [m["id"] for m in active.json()] == [b.id]
    assert (
        client.post(f"/api/v1/models/{b.id}/retire", headers=curator.headers).json()["status"]
        == "retired"
    )
    assert client.get("/api/v1/models/987654", headers=annotator.headers).status_code == 404


def test_majority_class_filter_and_assignable_users(
    client: TestClient, curator: Account, annotator: Account, synthetic_ply: Path
) -> None:
    scan = ready_scan(client, curator, synthetic_ply)
    sid, pid = int(scan["id"]), int(scan["project_id"])  # type: ignore[arg-type]
    h, w = int(scan["height"]), int(scan["width"])  # type: ignore[arg-type]
    pseudo = np.full((h, w), 2, np.uint8)
    pseudo[50:, :] = 4
    state = client.app.state  # type: ignore[attr-defined]
    with state.db.session_factory() as s:
        mv = models_service.register_model_version(s, project_id=pid, members=[{"name": "m"}])
        predictions_service.record_prediction(
            s,
            state.storage,
            scan_id=sid,
            model_version_id=mv.id,
            maps={"pseudo_label": pseudo, "mutual_info": np.zeros((h, w), np.float32)},
        )
    made = add(client, curator, sid, [0.1, 0.2, 0.3, 0.4, 0.5, 0.6])  # rows 0-10, 10-20, … 50-60
    assert [m["majority_class"] for m in made] == [2, 2, 2, 2, 2, 4]
    only4 = client.get(
        "/api/v1/review", params={"scan_id": sid, "class_id": 4}, headers=annotator.headers
    ).json()
    assert [i["id"] for i in only4] == [made[5]["id"]]
    r = client.get(
        "/api/v1/users/assignable", params={"project_id": pid}, headers=annotator.headers
    )
    assert r.status_code == 403  # an annotator member
    assert client.get("/api/v1/users/assignable", headers=annotator.headers).json() == []
    people = client.get(
        "/api/v1/users/assignable", params={"project_id": pid}, headers=curator.headers
    ).json()
    assert sorted(p["id"] for p in people) == sorted([annotator.id, curator.id])  # the members
    everywhere = client.get("/api/v1/users/assignable", headers=curator.headers).json()
    assert {annotator.id, curator.id} <= {p["id"] for p in everywhere}


def test_the_queue_says_its_total_beyond_the_page(
    client: TestClient, curator: Account, annotator: Account, synthetic_ply: Path
) -> None:
    scan = ready_scan(client, curator, synthetic_ply)
    sid = int(scan["id"])  # type: ignore[arg-type]
    made = add(client, curator, sid, [0.1 * k for k in range(1, 8)])
    r = client.get("/api/v1/review", params={"scan_id": sid, "limit": 3}, headers=annotator.headers)
    assert r.status_code == 200 and len(r.json()) == 3
    assert r.headers["x-total-count"] == "7"
    client.post(f"/api/v1/review/{made[0]['id']}/claim", headers=annotator.headers)
    r = client.get(
        "/api/v1/review",
        params={"scan_id": sid, "status": "open", "limit": 2, "offset": 4},
        headers=annotator.headers,
    )
    assert len(r.json()) == 2 and r.headers["x-total-count"] == "6"
