"""Importing a model version (``POST /projects/{id}/models``): member checkpoints checked against
the project, stored as blobs, registered as a candidate; its promotion queues the predictions a
training's promotion does, and a worker predicts with the imported weights."""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest
import sqlalchemy as sa
from fastapi.testclient import TestClient

from server.db import Job, JobType, Prediction, ReviewItem
from server.db.session import Database
from spherelabel.schemas import ClassSchema, load_schema
from tests.conftest import member_checkpoint, run_as_worker

from .conftest import Account, new_project, unique


def post_files(
    client: TestClient, who: Account, project_id: int, paths: list[Path], name: str = ""
) -> object:
    files = [("files", (p.name, p.read_bytes(), "application/octet-stream")) for p in paths]
    return client.post(
        f"/api/v1/projects/{project_id}/models", files=files, data={"name": name},
        headers=who.headers,
    )  # fmt: skip


@pytest.fixture()
def fitting(tmp_path: Path) -> list[Path]:
    """Two members that fit the tests' projects (1° grid, IRZ, Mangrove3D), one float16."""
    return [
        member_checkpoint(tmp_path / "0_unet_tiny.pt"),
        member_checkpoint(tmp_path / "1_unet_tiny.pt", half=True),
    ]


def test_import_registers_a_candidate_with_the_files_as_blobs(
    client: TestClient, curator: Account, fitting: list[Path]
) -> None:
    pid = int(new_project(client, curator)["id"])  # type: ignore[call-overload]
    r = post_files(client, curator, pid, fitting, name="from the lab")
    assert r.status_code == 201, r.text  # type: ignore[attr-defined]
    version = r.json()  # type: ignore[attr-defined]
    assert version["status"] == "candidate" and version["version"] == 1
    assert version["name"] == "from the lab" and version["job_id"] is None
    assert version["metrics"]["imported"] is True and "promote" in version["metrics"]["decision"]
    assert version["metrics"]["members"] == {"unet_tiny": 0.5}
    assert version["recipe"]["imported"] == [p.name for p in fitting]
    storage = client.app.state.storage  # type: ignore[attr-defined]
    for row, path in zip(version["members"], fitting, strict=True):
        assert row["name"] == "unet_tiny" and row["stack"] == "IRZ" and row["fusion"] == "early"
        assert row["in_channels"] == 3 and row["best_epoch"] == 2 and row["seed"] == 0
        assert row["imported_from"] == path.name
        sha = hashlib.sha256(path.read_bytes()).hexdigest()
        assert row["weights_sha256"] == sha and storage.path(sha).read_bytes() == path.read_bytes()
    listed = client.get(f"/api/v1/projects/{pid}/models", headers=curator.headers).json()
    assert [v["id"] for v in listed] == [version["id"]]


def refused(client: TestClient, who: Account, pid: int, paths: list[Path]) -> str:
    r = post_files(client, who, pid, paths)
    assert r.status_code == 422, r.text  # type: ignore[attr-defined]
    return str(r.json()["detail"])  # type: ignore[attr-defined]


def test_checkpoints_that_do_not_fit_the_project_are_422_naming_the_mismatch(
    client: TestClient, curator: Account, tmp_path: Path, fitting: list[Path]
) -> None:
    project = new_project(client, curator)
    pid = int(project["id"])  # type: ignore[call-overload]
    m3d = load_schema("mangrove3d").model_dump()
    renamed = ClassSchema.model_validate(
        {**m3d, "classes": [{**c, "name": "Leaves"} if c["id"] == 3 else c for c in m3d["classes"]]}
    )
    classes = member_checkpoint(tmp_path / "classes.pt", class_schema=renamed)
    detail = refused(client, curator, pid, [fitting[0], classes])
    assert detail.startswith(f"classes.pt does not fit project {project['name']!r}")
    assert "class 3 is 'Leaves' in the checkpoint" in detail and "'Canopy' in the project" in detail
    grid = member_checkpoint(tmp_path / "grid.pt", grid={"step_v_deg": 0.5, "step_h_deg": 0.5})
    detail = refused(client, curator, pid, [grid])
    assert "grid step_v_deg is 0.5 in the checkpoint, 1.0 in the project" in detail
    stack = member_checkpoint(tmp_path / "stack.pt", stack="IRZ_raw")  # the project has no raw maps
    detail = refused(client, curator, pid, [stack])
    assert "stack IRZ_raw" in detail and "have no IRZ_raw maps" in detail
    junk = tmp_path / "notes.pt"
    junk.write_bytes(b"these are no weights")
    detail = refused(client, curator, pid, [fitting[0], junk])
    assert detail == "notes.pt: not a SphereLabel member checkpoint (no torch.save zip archive)"
    # nothing was registered by any refused request
    assert client.get(f"/api/v1/projects/{pid}/models", headers=curator.headers).json() == []


def test_only_the_projects_curators_import(
    client: TestClient, curator: Account, annotator: Account, fitting: list[Path]
) -> None:
    pid = int(new_project(client, curator)["id"])  # type: ignore[call-overload]
    assert post_files(client, annotator, pid, fitting).status_code == 403  # type: ignore[attr-defined]
    outsider_project = int(new_project(client, curator, team=False)["id"])  # type: ignore[call-overload]
    r = post_files(client, annotator, outsider_project, fitting)
    assert r.status_code == 404, r.text  # type: ignore[attr-defined]
    assert post_files(client, curator, 2**31 - 1, fitting).status_code == 404  # type: ignore[attr-defined]


def test_promoting_an_imported_version_predicts_with_it(
    client: TestClient,
    curator: Account,
    database: Database,
    synthetic_ply: Path,
    fitting: list[Path],
) -> None:
    pid = int(new_project(client, curator, name=unique("imported"))["id"])  # type: ignore[call-overload]
    r = client.post(
        f"/api/v1/projects/{pid}/scans",
        params={"filename": synthetic_ply.name, "import_labels": "false"},  # no human labels
        content=synthetic_ply.read_bytes(),
        headers={**curator.headers, "Content-Type": "application/octet-stream"},
    )
    assert r.status_code == 201, r.text
    scan = r.json()[0]
    settings = client.app.state.settings  # type: ignore[attr-defined]
    run_as_worker(settings, int(scan["ingest_job_id"]))
    version = post_files(client, curator, pid, fitting).json()  # type: ignore[attr-defined]
    r = client.post(f"/api/v1/models/{version['id']}/promote", headers=curator.headers)
    assert r.status_code == 200 and r.json()["status"] == "active", r.text
    with database.session_factory() as session:
        jobs = list(
            session.scalars(
                sa.select(Job).where(Job.project_id == pid, Job.type == JobType.predict)
            )
        )
    (job,) = jobs  # the refresh of a training's promotion: one job for the unlabelled scan
    assert job.payload["scan_ids"] == [scan["id"]]
    assert job.payload["model_version_id"] == version["id"]
    assert job.created_by_id == curator.id
    # promoting the active version again queues nothing more
    client.post(f"/api/v1/models/{version['id']}/promote", headers=curator.headers)
    run_as_worker(settings, job.id)  # the worker loads the imported (float16) weights
    detail = client.get(f"/api/v1/jobs/{job.id}", headers=curator.headers).json()
    assert detail["status"] == "succeeded", detail
    with database.session_factory() as session:
        n_jobs = session.scalar(
            sa.select(sa.func.count()).select_from(Job)
            .where(Job.project_id == pid, Job.type == JobType.predict)
        )  # fmt: skip
        pred = session.scalar(sa.select(Prediction).where(Prediction.scan_id == scan["id"]))
        items = session.scalar(
            sa.select(sa.func.count()).select_from(ReviewItem).where(ReviewItem.project_id == pid)
        )
    assert n_jobs == 1
    assert pred is not None and pred.model_version_id == version["id"]
    assert detail["result"]["review_items"] == items
