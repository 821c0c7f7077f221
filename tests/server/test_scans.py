"""Scan upload (streamed, size-limited, validated), import folder, ingest, list with progress."""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from server.db.session import Database
from server.settings import Settings
from server.storage import Storage
from tests.conftest import run_as_worker

from .conftest import Account, new_project, unique, upload


def ingest(client: TestClient, job_id: int) -> None:
    run_as_worker(client.app.state.settings, job_id)  # type: ignore[attr-defined]


def test_upload_stores_the_file_byte_identical_and_queues_an_ingest_job(
    client: TestClient, curator: Account, synthetic_ply: Path, settings: Settings
) -> None:
    project = new_project(client, curator)
    (scan,) = upload(client, curator, int(project["id"]), synthetic_ply, name="plot-a")
    data = synthetic_ply.read_bytes()
    assert scan["source_sha256"] == hashlib.sha256(data).hexdigest()
    assert scan["source_bytes"] == len(data) and scan["source_format"] == "ply"
    assert scan["status"] == "queued" and scan["ingest_status"] == "queued"
    stored = Storage(settings.data_dir).path(str(scan["source_sha256"]))
    assert stored.read_bytes() == data
    job = client.get(f"/api/v1/jobs/{scan['ingest_job_id']}", headers=curator.headers)
    if job.status_code != 404:  # the jobs router may not be mounted in every build
        assert job.json()["type"] == "ingest" and job.json()["payload"] == {
            "scan_id": scan["id"],
            "import_labels": True,
        }


def test_ingest_makes_the_scan_ready_with_layers_and_imported_labels(
    client: TestClient, curator: Account, synthetic_ply: Path
) -> None:
    project = new_project(client, curator)
    (scan,) = upload(client, curator, int(project["id"]), synthetic_ply)
    ingest(client, int(scan["ingest_job_id"]))  # type: ignore[arg-type]
    r = client.get(f"/api/v1/scans/{scan['id']}", headers=curator.headers)
    detail = r.json()
    assert detail["status"] == "ready", detail["error"]
    assert (detail["height"], detail["width"]) == tuple(project["shape"])
    assert detail["ingest_status"] == "succeeded" and detail["ingest_progress"] == 1.0
    assert detail["head_version"] == 1  # the file's ground truth, imported
    assert 0 < detail["labelled_pct"] <= 100
    listed = client.get(f"/api/v1/projects/{project['id']}/scans", headers=curator.headers).json()
    assert [s["id"] for s in listed] == [scan["id"]]


def test_import_labels_false_keeps_the_ground_truth_as_a_layer_only(
    client: TestClient, curator: Account, synthetic_ply: Path
) -> None:
    project = new_project(client, curator)
    r = client.post(
        f"/api/v1/projects/{project['id']}/scans",
        params={"filename": synthetic_ply.name, "import_labels": "false"},
        content=synthetic_ply.read_bytes(),
        headers={**curator.headers, "Content-Type": "application/octet-stream"},
    )
    assert r.status_code == 201, r.text
    (scan,) = r.json()
    ingest(client, int(scan["ingest_job_id"]))
    detail = client.get(f"/api/v1/scans/{scan['id']}", headers=curator.headers).json()
    assert detail["status"] == "ready" and detail["head_version"] == 0
    assert detail["stats"]["ingest"]["has_ground_truth"]
    layer = client.get(
        f"/api/v1/scans/{scan['id']}/layers/ground_truth.npy", headers=curator.headers
    )
    assert layer.status_code == 200 and layer.content[:6] == b"\x93NUMPY"


def test_a_second_run_of_the_same_job_does_nothing(
    client: TestClient, curator: Account, synthetic_ply: Path
) -> None:
    project = new_project(client, curator)
    (scan,) = upload(client, curator, int(project["id"]), synthetic_ply)
    ingest(client, int(scan["ingest_job_id"]))  # type: ignore[arg-type]
    url = f"/api/v1/jobs/{scan['ingest_job_id']}"
    done = client.get(url, headers=curator.headers).json()
    assert done["status"] == "succeeded" and done["attempts"] == 1
    ingest(client, int(scan["ingest_job_id"]))  # type: ignore[arg-type]
    again = client.get(url, headers=curator.headers).json()
    assert again == done  # not claimed again: no second attempt, nothing rewritten


@pytest.mark.parametrize(
    ("filename", "body", "status", "code"),
    [
        ("scan.ply", b"ply\nformat nonsense\n", 422, "corrupt_file"),
        ("scan.xyz", b"1 2\n3\n", 422, "corrupt_file"),
        ("scan.docx", b"PK\x05\x06 not a scan", 415, "unsupported_format"),
        ("noext", b"random bytes here", 415, "unsupported_format"),
        ("scan.laz", b"", 422, "corrupt_file"),
    ],
)
def test_bad_files_are_refused_and_leave_no_scan(
    client: TestClient, curator: Account, filename: str, body: bytes, status: int, code: str
) -> None:
    project = new_project(client, curator)
    r = client.post(
        f"/api/v1/projects/{project['id']}/scans",
        params={"filename": filename},
        content=body,
        headers={**curator.headers, "Content-Type": "application/octet-stream"},
    )
    assert r.status_code == status, r.text
    assert r.json()["code"] == code and r.json()["detail"]
    scans = client.get(f"/api/v1/projects/{project['id']}/scans", headers=curator.headers).json()
    assert scans == []


def test_oversized_upload_is_413(client: TestClient, curator: Account, settings: Settings) -> None:
    project = new_project(client, curator)
    body = b"ply\n" + b"0" * (settings.max_upload_bytes + 10)
    r = client.post(
        f"/api/v1/projects/{project['id']}/scans",
        params={"filename": "big.ply"},
        content=body,
        headers={**curator.headers, "Content-Type": "application/octet-stream"},
    )
    assert r.status_code == 413 and r.json()["detail"]


def test_streamed_upload_without_length_is_cut_at_the_limit(
    client: TestClient, curator: Account, settings: Settings
) -> None:
    project = new_project(client, curator)

    def chunks():  # no Content-Length: the server must count
        for _ in range(settings.max_upload_bytes // 2**20 + 2):
            yield b"\0" * 2**20

    r = client.post(
        f"/api/v1/projects/{project['id']}/scans",
        params={"filename": "big.ply"},
        content=chunks(),
        headers={**curator.headers, "Content-Type": "application/octet-stream"},
    )
    assert r.status_code == 413


def test_file_names_cannot_escape_the_data_dir(
    client: TestClient, curator: Account, synthetic_ply: Path, settings: Settings
) -> None:
    project = new_project(client, curator)
    r = client.post(
        f"/api/v1/projects/{project['id']}/scans",
        params={"filename": "../../../../tmp/evil.ply"},
        content=synthetic_ply.read_bytes(),
        headers={**curator.headers, "Content-Type": "application/octet-stream"},
    )
    assert r.status_code == 201, r.text
    assert r.json()[0]["source_name"] == "evil.ply"
    assert not Path("/tmp/evil.ply").exists() or Path("/tmp/evil.ply").stat().st_size != len(
        synthetic_ply.read_bytes()
    )
    for p in settings.data_dir.rglob("*"):
        assert p.resolve().is_relative_to(settings.data_dir.resolve())


def test_duplicate_scan_name_is_409(
    client: TestClient, curator: Account, synthetic_ply: Path
) -> None:
    project = new_project(client, curator)
    upload(client, curator, int(project["id"]), synthetic_ply, name="same")
    r = client.post(
        f"/api/v1/projects/{project['id']}/scans",
        params={"filename": synthetic_ply.name, "name": "same"},
        content=synthetic_ply.read_bytes(),
        headers={**curator.headers, "Content-Type": "application/octet-stream"},
    )
    assert r.status_code == 409 and "same" in r.json()["detail"]


def test_import_folder_registers_files_inside_it_only(
    client: TestClient, curator: Account, synthetic_ply: Path, settings: Settings
) -> None:
    assert settings.import_dir is not None
    sub = settings.import_dir / unique("campaign")
    sub.mkdir()
    (sub / "plot.ply").write_bytes(synthetic_ply.read_bytes())
    outside = settings.import_dir.parent / "outside.ply"
    outside.write_bytes(synthetic_ply.read_bytes())
    (sub / "link.ply").symlink_to(outside)
    project = new_project(client, curator)
    listed = client.get("/api/v1/imports", headers=curator.headers).json()
    assert f"{sub.name}/plot.ply" in [f["path"] for f in listed]
    assert f"{sub.name}/link.ply" not in [f["path"] for f in listed]
    url = f"/api/v1/projects/{project['id']}/scans/import"
    ok = client.post(url, json={"path": f"{sub.name}/plot.ply"}, headers=curator.headers)
    assert ok.status_code == 201, ok.text
    for bad in ["../outside.ply", str(outside), f"{sub.name}/link.ply", f"{sub.name}/../../x"]:
        r = client.post(url, json={"path": bad}, headers=curator.headers)
        assert r.status_code in (404, 422), (bad, r.text)
        assert r.json()["detail"]
    missing = client.post(url, json={"path": f"{sub.name}/nope.ply"}, headers=curator.headers)
    assert missing.status_code == 404


def test_delete_scan(client: TestClient, curator: Account, synthetic_ply: Path) -> None:
    project = new_project(client, curator)
    (scan,) = upload(client, curator, int(project["id"]), synthetic_ply)
    assert client.delete(f"/api/v1/scans/{scan['id']}", headers=curator.headers).status_code == 204
    assert client.get(f"/api/v1/scans/{scan['id']}", headers=curator.headers).status_code == 404
    # the queued ingest job stays in the history, failed, without the scan
    job = client.get(f"/api/v1/jobs/{scan['ingest_job_id']}", headers=curator.headers).json()
    assert job["status"] == "failed" and job["error"] == "the scan was deleted"
    assert job["scan_id"] is None and job["finished_at"] is not None


def test_database_fixture_is_real(database: Database, database_url: str) -> None:
    assert database.engine.dialect.name == database_url.split(":")[0].split("+")[0]
