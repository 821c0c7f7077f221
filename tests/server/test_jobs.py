"""Jobs: create (typed payloads), list, get, cancel, worker transitions, SSE progress."""

from __future__ import annotations

import json
import threading
import time

from fastapi.testclient import TestClient

from server.db import JobStatus
from server.services import jobs as jobs_service

from .conftest import Account, new_project


def test_create_list_get_cancel(client: TestClient, curator: Account, annotator: Account) -> None:
    project = new_project(client, curator)
    body = {"type": "train", "payload": {"project_id": project["id"], "members": 3}}
    assert client.post("/api/v1/jobs", json=body, headers=annotator.headers).status_code == 403
    r = client.post("/api/v1/jobs", json=body, headers=curator.headers)
    assert r.status_code == 201, r.text
    job = r.json()
    assert job["status"] == "queued" and job["payload"]["members"] == 3
    assert job["payload"]["epochs"] == 50  # defaults are filled in and stored
    listed = client.get(
        "/api/v1/jobs", params={"project_id": project["id"]}, headers=annotator.headers
    ).json()
    assert [j["id"] for j in listed] == [job["id"]]
    got = client.get(f"/api/v1/jobs/{job['id']}", headers=annotator.headers).json()
    assert got["log"] == ""
    c = client.post(f"/api/v1/jobs/{job['id']}/cancel", headers=curator.headers)
    assert c.status_code == 200 and c.json()["status"] == "cancelled"
    again = client.post(f"/api/v1/jobs/{job['id']}/cancel", headers=curator.headers)
    assert again.status_code == 200  # idempotent


def test_bad_payloads_and_unknown_references(client: TestClient, curator: Account) -> None:
    bad = [
        {"type": "train", "payload": {"project_id": 1, "members": 0}},
        {"type": "dance", "payload": {}},
        {"type": "export", "payload": {"scan_ids": []}},
        {"type": "train", "payload": {"project_id": 1, "surprise": True}},
    ]
    for body in bad:
        r = client.post("/api/v1/jobs", json=body, headers=curator.headers)
        assert r.status_code == 422, (body, r.text)
    r = client.post(
        "/api/v1/jobs",
        json={"type": "predict", "payload": {"project_id": 10**8}},
        headers=curator.headers,
    )
    assert r.status_code == 404 and "project" in r.json()["detail"]
    r = client.post(
        "/api/v1/jobs",
        json={"type": "export", "payload": {"scan_ids": [10**8]}},
        headers=curator.headers,
    )
    assert r.status_code == 404 and "scan" in r.json()["detail"]


def test_worker_transitions_are_guarded(client: TestClient, curator: Account) -> None:
    project = new_project(client, curator)
    job = client.post(
        "/api/v1/jobs",
        json={"type": "evaluate", "payload": {"project_id": project["id"]}},
        headers=curator.headers,
    ).json()
    factory = client.app.state.db.session_factory  # type: ignore[attr-defined]
    with factory() as s:
        assert jobs_service.start_job(s, job_id=job["id"], worker="w1")
    with factory() as s:
        assert not jobs_service.start_job(s, job_id=job["id"], worker="w2")  # taken
    client.post(f"/api/v1/jobs/{job['id']}/cancel", headers=curator.headers)
    with factory() as s:
        assert jobs_service.report_progress(s, job_id=job["id"], fraction=0.5, message="half")
        jobs_service.append_log(s, job_id=job["id"], text="line one")
        jobs_service.finish_job(s, job_id=job["id"], status=JobStatus.cancelled, message="stopped")
    got = client.get(f"/api/v1/jobs/{job['id']}", headers=curator.headers).json()
    assert got["status"] == "cancelled" and got["worker"] == "w1" and "line one" in got["log"]
    r = client.post(f"/api/v1/jobs/{job['id']}/cancel", headers=curator.headers)
    assert r.status_code == 200


def test_finished_job_cannot_be_cancelled(client: TestClient, curator: Account) -> None:
    project = new_project(client, curator)
    job = client.post(
        "/api/v1/jobs",
        json={"type": "evaluate", "payload": {"project_id": project["id"]}},
        headers=curator.headers,
    ).json()
    factory = client.app.state.db.session_factory  # type: ignore[attr-defined]
    with factory() as s:
        jobs_service.start_job(s, job_id=job["id"])
        jobs_service.finish_job(
            s, job_id=job["id"], status=JobStatus.succeeded, result={"miou": 0.7}
        )
    r = client.post(f"/api/v1/jobs/{job['id']}/cancel", headers=curator.headers)
    assert r.status_code == 409 and r.json()["status"] == "succeeded"


def test_server_sent_events_follow_progress_to_the_end(
    client: TestClient, curator: Account, annotator: Account
) -> None:
    project = new_project(client, curator)
    job = client.post(
        "/api/v1/jobs",
        json={"type": "evaluate", "payload": {"project_id": project["id"]}},
        headers=curator.headers,
    ).json()
    factory = client.app.state.db.session_factory  # type: ignore[attr-defined]

    def worker() -> None:
        with factory() as s:
            jobs_service.start_job(s, job_id=job["id"])
            for k in range(1, 4):
                time.sleep(0.15)
                jobs_service.report_progress(
                    s, job_id=job["id"], fraction=k / 4, message=f"step {k}"
                )
            time.sleep(0.15)
            jobs_service.finish_job(s, job_id=job["id"], status=JobStatus.succeeded)

    t = threading.Thread(target=worker)
    t.start()
    events: list[tuple[str, dict[str, object]]] = []
    url = f"/api/v1/jobs/{job['id']}/events?access_token={annotator.token}"
    with client.stream("GET", url) as r:
        assert r.status_code == 200 and r.headers["content-type"].startswith("text/event-stream")
        name = ""
        for line in r.iter_lines():
            if line.startswith("event:"):
                name = line.split(":", 1)[1].strip()
            elif line.startswith("data:"):
                events.append((name, json.loads(line.split(":", 1)[1])))
            if events and events[-1][0] == "end":
                break
    t.join()
    kinds = [e[0] for e in events]
    assert kinds[-1] == "end" and events[-1][1]["status"] == "succeeded"
    progress = [float(e[1]["progress"]) for e in events if e[0] == "progress"]  # type: ignore[arg-type]
    assert progress == sorted(progress) and len(progress) >= 3


def test_events_need_a_token_and_a_job(client: TestClient, annotator: Account) -> None:
    assert client.get("/api/v1/jobs/1/events").status_code == 401
    r = client.get("/api/v1/jobs/987654/events", headers=annotator.headers)
    assert r.status_code == 404


def test_jobs_with_a_stale_heartbeat_are_requeued_then_failed(
    client: TestClient, curator: Account
) -> None:
    import sqlalchemy as sa

    from server.db import Job, utcnow

    project = new_project(client, curator)
    job = client.post(
        "/api/v1/jobs",
        json={"type": "evaluate", "payload": {"project_id": project["id"]}},
        headers=curator.headers,
    ).json()
    factory = client.app.state.db.session_factory  # type: ignore[attr-defined]
    old = utcnow().replace(year=2000)
    for attempt in (1, 2):
        with factory() as s:
            assert jobs_service.start_job(s, job_id=job["id"], worker=f"w{attempt}")
            s.execute(sa.update(Job).where(Job.id == job["id"]).values(heartbeat_at=old))
            s.commit()
            again, dead = jobs_service.requeue_stale(s, stale_after_s=60, max_attempts=2)
        got = client.get(f"/api/v1/jobs/{job['id']}", headers=curator.headers).json()
        if attempt == 1:
            assert job["id"] in again and got["status"] == "queued"
        else:
            assert job["id"] in dead and got["status"] == "failed" and "heartbeat" in got["error"]
