"""Requests that cannot succeed are refused when they arrive, not after work was queued or written:
train jobs naming an unknown member or stack, or a stack the project's scans lack (422 at POST
/jobs); an upload whose scan name is taken (409, and its file is not kept)."""

from __future__ import annotations

from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from contracts.jobs import MemberName
from models.registry import member_names

from .conftest import Account, new_project, upload


def test_the_contract_names_exactly_the_registered_members() -> None:
    assert sorted(MemberName.__args__) == member_names()  # type: ignore[attr-defined]


def train(client: TestClient, who: Account, project_id: int, **options: object) -> object:
    body = {"type": "train", "payload": {"project_id": project_id, "options": options}}
    return client.post("/api/v1/jobs", json=body, headers=who.headers)


@pytest.mark.parametrize(
    ("options", "code"),
    [
        ({"member_names": ["unet_r18", "resnet_9000"]}, "validation_error"),
        ({"stack": "IRZ_XYZ"}, "unknown_stack"),
        ({"stack": "IRZ_PCA"}, "stack_not_in_project"),  # the project computed IRZ, N3, CAP
    ],
)
def test_a_train_job_that_cannot_run_is_422_at_submission(
    client: TestClient, curator: Account, options: dict[str, object], code: str
) -> None:
    project = new_project(client, curator)
    r = train(client, curator, int(project["id"]), **options)  # type: ignore[arg-type]
    assert r.status_code == 422, r.text  # type: ignore[attr-defined]
    body = r.json()  # type: ignore[attr-defined]
    assert body["code"] == code and body["detail"]
    params = {"project_id": project["id"], "type": "train"}
    listed = client.get("/api/v1/jobs", params=params, headers=curator.headers).json()
    assert listed == []  # nothing was queued


def test_a_train_job_on_the_projects_stacks_is_accepted(
    client: TestClient, curator: Account
) -> None:
    project = new_project(client, curator)
    r = train(client, curator, int(project["id"]), stack="IRZ_N3", member_names=["unet_tiny"])
    assert r.status_code == 201, r.text  # type: ignore[attr-defined]


def test_an_upload_whose_name_is_taken_is_409_and_leaves_no_blob(
    client: TestClient, curator: Account, synthetic_ply: Path, tmp_path: Path
) -> None:
    project = new_project(client, curator)
    upload(client, curator, int(project["id"]), synthetic_ply, name="plot-a")
    other = tmp_path / "other.ply"
    other.write_bytes(synthetic_ply.read_bytes().replace(b"end_header", b"comment x\nend_header"))
    storage = client.app.state.storage  # type: ignore[attr-defined]
    before = sorted(p.name for p in storage.blob_dir.glob("??/*"))
    r = client.post(
        f"/api/v1/projects/{project['id']}/scans",
        params={"filename": "other.ply", "name": "plot-a"},
        content=other.read_bytes(),
        headers={**curator.headers, "Content-Type": "application/octet-stream"},
    )
    assert r.status_code == 409 and "plot-a" in r.json()["detail"], r.text
    assert sorted(p.name for p in storage.blob_dir.glob("??/*")) == before
    assert not list(storage.tmp_dir.glob("blob-*"))  # the upload's temp file went too
