"""Jobs: create (typed payloads), list, get, cancel, worker transitions, SSE progress."""

from __future__ import annotations

import json
import threading
import time
from typing import Any

import pytest
from fastapi.testclient import TestClient
from pydantic import BaseModel, TypeAdapter
from sqlalchemy.exc import IntegrityError

from server.db import Job, JobStatus, JobType, ModelStatus, ModelVersion, User
from server.schemas.jobs import JobCreate
from server.services import jobs as jobs_service
from server.services import models as models_service
from server.settings import Settings
from workers import job_rows

from .conftest import Account, new_project


def submit_evaluate(
    client: TestClient, curator: Account, project: dict[str, object]
) -> dict[str, Any]:
    """POST an evaluate job of ``project`` (the cheapest job type); its JSON."""
    r = client.post(
        "/api/v1/jobs",
        json={"type": "evaluate", "payload": {"project_id": project["id"]}},
        headers=curator.headers,
    )
    assert r.status_code == 201, r.text
    return dict(r.json())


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
    job = submit_evaluate(client, curator, project)
    factory = client.app.state.db.session_factory  # type: ignore[attr-defined]
    with factory() as s:
        assert job_rows.start_job(s, job_id=job["id"], worker="w1")
    with factory() as s:
        assert not job_rows.start_job(s, job_id=job["id"], worker="w2")  # taken
    client.post(f"/api/v1/jobs/{job['id']}/cancel", headers=curator.headers)
    with factory() as s:
        assert job_rows.report_progress(s, job_id=job["id"], fraction=0.5, message="half")
        job_rows.append_log(s, job_id=job["id"], text="line one")
        job_rows.finish_job(s, job_id=job["id"], status=JobStatus.cancelled, message="stopped")
    got = client.get(f"/api/v1/jobs/{job['id']}", headers=curator.headers).json()
    assert got["status"] == "cancelled" and got["worker"] == "w1" and "line one" in got["log"]
    r = client.post(f"/api/v1/jobs/{job['id']}/cancel", headers=curator.headers)
    assert r.status_code == 200


def test_finished_job_cannot_be_cancelled(client: TestClient, curator: Account) -> None:
    project = new_project(client, curator)
    job = submit_evaluate(client, curator, project)
    factory = client.app.state.db.session_factory  # type: ignore[attr-defined]
    with factory() as s:
        job_rows.start_job(s, job_id=job["id"])
        job_rows.finish_job(s, job_id=job["id"], status=JobStatus.succeeded, result={"miou": 0.7})
    r = client.post(f"/api/v1/jobs/{job['id']}/cancel", headers=curator.headers)
    assert r.status_code == 409 and r.json()["status"] == "succeeded"


def test_server_sent_events_follow_progress_to_the_end(
    client: TestClient, curator: Account, annotator: Account
) -> None:
    project = new_project(client, curator)
    job = submit_evaluate(client, curator, project)
    factory = client.app.state.db.session_factory  # type: ignore[attr-defined]

    def worker() -> None:
        with factory() as s:
            job_rows.start_job(s, job_id=job["id"])
            for k in range(1, 4):
                time.sleep(0.15)
                job_rows.report_progress(s, job_id=job["id"], fraction=k / 4, message=f"step {k}")
            time.sleep(0.15)
            job_rows.finish_job(s, job_id=job["id"], status=JobStatus.succeeded)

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
    job = submit_evaluate(client, curator, project)
    factory = client.app.state.db.session_factory  # type: ignore[attr-defined]
    old = utcnow().replace(year=2000)
    for attempt in (1, 2):
        with factory() as s:
            assert job_rows.start_job(s, job_id=job["id"], worker=f"w{attempt}")
            s.execute(sa.update(Job).where(Job.id == job["id"]).values(heartbeat_at=old))
            s.commit()
            again, dead = job_rows.requeue_stale(s, stale_after_s=60, max_attempts=2)
        got = client.get(f"/api/v1/jobs/{job['id']}", headers=curator.headers).json()
        if attempt == 1:
            assert job["id"] in again and got["status"] == "queued"
        else:
            assert job["id"] in dead and got["status"] == "failed" and "heartbeat" in got["error"]


def test_a_new_job_is_put_on_the_queue(
    client: TestClient, curator: Account, settings: Settings
) -> None:
    from contracts.queue import build_huey, queued_job_ids

    project = new_project(client, curator)
    job = submit_evaluate(client, curator, project)
    assert job["id"] in queued_job_ids(build_huey(settings.huey_url))


def test_train_options_are_checked_at_submission(client: TestClient, curator: Account) -> None:
    project = new_project(client, curator)
    for options in (
        {"lr": -1.0},
        {"surprise": 1},
        {"fusion": "late"},
        {"batch_size": 1},
        {"time_budget_s": 0},
    ):
        body = {"type": "train", "payload": {"project_id": project["id"], "options": options}}
        r = client.post("/api/v1/jobs", json=body, headers=curator.headers)
        assert r.status_code == 422, (options, r.text)
    body = {"type": "train", "payload": {"project_id": project["id"], "options": {"lr": 0.01}}}
    r = client.post("/api/v1/jobs", json=body, headers=curator.headers)
    assert r.status_code == 201 and r.json()["payload"]["options"]["lr"] == 0.01


def test_only_the_worker_running_a_job_may_report_and_finish_it(
    client: TestClient, curator: Account
) -> None:
    project = new_project(client, curator)
    job = submit_evaluate(client, curator, project)
    factory = client.app.state.db.session_factory  # type: ignore[attr-defined]
    with factory() as s:
        assert job_rows.start_job(s, job_id=job["id"], worker="now")
        job_rows.report_progress(s, job_id=job["id"], fraction=0.9, message="x", worker="old")
        assert not job_rows.finish_job(
            s, job_id=job["id"], status=JobStatus.failed, error="stale", worker="old"
        )
        got = jobs_service.get_job(s, job_id=job["id"])
        s.refresh(got)
        assert got.status is JobStatus.running and got.progress == 0.0
        job_rows.report_progress(s, job_id=job["id"], fraction=0.5, message="y", worker="now")
        assert job_rows.finish_job(s, job_id=job["id"], status=JobStatus.succeeded, worker="now")
        s.refresh(got)
        assert got.status is JobStatus.succeeded


def test_member_jobs_point_at_their_parent(client: TestClient, curator: Account) -> None:
    class Member(BaseModel):
        project_id: int
        parent_job_id: int

    project = new_project(client, curator)
    parent = client.post(
        "/api/v1/jobs",
        json={"type": "train", "payload": {"project_id": project["id"]}},
        headers=curator.headers,
    ).json()
    factory = client.app.state.db.session_factory  # type: ignore[attr-defined]
    with factory() as s:
        child = jobs_service.new_job(
            type=JobType.train,
            payload=Member(project_id=int(project["id"]), parent_job_id=parent["id"]),
            user=None,
            project_id=int(project["id"]),
        )
        s.add(child)
        s.commit()
        assert child.parent_id == parent["id"]
        assert s.get(Job, parent["id"]).parent_id is None  # type: ignore[union-attr]
    got = client.get(f"/api/v1/jobs/{child.id}", headers=curator.headers).json()
    assert got["parent_id"] == parent["id"] and parent["parent_id"] is None
    pid = {"project_id": project["id"]}
    members = client.get("/api/v1/jobs", params={**pid, "parent_id": parent["id"]},
                         headers=curator.headers).json()  # fmt: skip
    top = client.get("/api/v1/jobs", params={**pid, "top_level": True}, headers=curator.headers)
    assert [j["id"] for j in members] == [child.id]
    assert [j["id"] for j in top.json()] == [parent["id"]]


def test_a_version_is_registered_once_per_job(client: TestClient, curator: Account) -> None:
    project = new_project(client, curator)
    job = client.post(
        "/api/v1/jobs",
        json={"type": "train", "payload": {"project_id": project["id"]}},
        headers=curator.headers,
    ).json()
    factory = client.app.state.db.session_factory  # type: ignore[attr-defined]
    pid = int(project["id"])  # type: ignore[arg-type]
    with factory() as s:
        first = models_service.register_model_version(
            s, project_id=pid, members=[{"name": "a"}], job_id=job["id"]
        )
    with factory() as s:
        again = models_service.register_model_version(
            s, project_id=pid, members=[{"name": "b"}], job_id=job["id"]
        )
        other = models_service.register_model_version(s, project_id=pid, members=[{"name": "c"}])
    assert again.id == first.id and again.members == [{"name": "a"}]
    assert other.version == first.version + 1
    with factory() as s:  # the index itself refuses a second row of the job
        s.add(
            ModelVersion(
                project_id=pid,
                version=99,
                status=ModelStatus.candidate,
                members=[],
                job_id=job["id"],
            )
        )
        with pytest.raises(IntegrityError):
            s.commit()


def test_export_job_files_download(
    client: TestClient, curator: Account, annotator: Account, settings: Settings
) -> None:
    project = new_project(client, curator)
    factory = client.app.state.db.session_factory  # type: ignore[attr-defined]
    storage = client.app.state.storage  # type: ignore[attr-defined]
    blob = storage.put_bytes(b"ply\nformat ascii 1.0\nend_header\n")
    with factory() as s:
        job = Job(
            type=JobType.export,
            status=JobStatus.succeeded,
            payload={"scan_ids": [1]},
            project_id=int(project["id"]),  # type: ignore[arg-type]
            result={
                "files": [
                    {"scan_id": 1, "name": "tree.ply", "sha256": blob.sha256, "bytes": blob.size}
                ]
            },  # fmt: skip
        )
        s.add(job)
        s.commit()
        job_id = job.id
    url = f"/api/v1/jobs/{job_id}/files/tree.ply"
    assert client.get(url, headers=annotator.headers).status_code == 403
    r = client.get(url, headers=curator.headers)
    assert r.status_code == 200 and r.content.startswith(b"ply\n")
    assert r.headers["content-disposition"] == 'attachment; filename="tree.ply"'
    assert r.headers["etag"] == f'"{blob.sha256[:32]}"'
    missing = client.get(f"/api/v1/jobs/{job_id}/files/other.ply", headers=curator.headers)
    assert missing.status_code == 404 and "other.ply" in missing.json()["detail"]
    plain = submit_evaluate(client, curator, project)
    r = client.get(f"/api/v1/jobs/{plain['id']}/files/tree.ply", headers=curator.headers)
    assert r.status_code == 404 and "export" in r.json()["detail"]


def test_a_queue_that_is_down_does_not_fail_the_submission(
    client: TestClient, curator: Account, settings: Settings, caplog: pytest.LogCaptureFixture
) -> None:
    project = new_project(client, curator)
    down = settings.model_copy(update={"queue_url": "redis://127.0.0.1:1/0"})  # nothing listens
    body = TypeAdapter(JobCreate).validate_python(
        {"type": "evaluate", "payload": {"project_id": project["id"]}}
    )
    factory = client.app.state.db.session_factory  # type: ignore[attr-defined]
    with factory() as s:
        user = s.get(User, curator.id)
        assert user is not None
        job = jobs_service.submit_job(s, body=body, user=user, settings=down)
    assert job.status is JobStatus.queued and "could not enqueue" in caplog.text
