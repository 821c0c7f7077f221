"""Exports: a mask PNG named after the scan; the dataset archive; projects API basics."""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

import numpy as np
from fastapi.testclient import TestClient
from PIL import Image

from .conftest import Account, ingested, new_project


def test_mask_export_and_dataset_archive(
    client: TestClient, curator: Account, annotator: Account, synthetic_ply: Path
) -> None:
    scan = ingested(client, curator, synthetic_ply)
    sid, pid = scan["id"], scan["project_id"]
    r = client.get(f"/api/v1/scans/{sid}/export/mask.png", headers=annotator.headers)
    assert r.status_code == 200 and r.headers["content-type"] == "image/png"
    assert f'filename="{scan["name"]}.png"' in r.headers["content-disposition"]
    mask = np.asarray(Image.open(io.BytesIO(r.content)))
    assert mask.shape == (scan["height"], scan["width"]) and mask.dtype == np.uint8
    v1 = client.get(f"/api/v1/scans/{sid}/export/mask.png?version=1", headers=annotator.headers)
    assert v1.content == r.content
    missing = client.get(
        f"/api/v1/scans/{sid}/export/mask.png?version=9", headers=annotator.headers
    )
    assert missing.status_code == 404
    assert (
        client.get(
            f"/api/v1/projects/{pid}/export/dataset.zip", headers=annotator.headers
        ).status_code
        == 403
    )
    z = client.get(f"/api/v1/projects/{pid}/export/dataset.zip", headers=curator.headers)
    assert z.status_code == 200 and z.headers["content-type"] == "application/zip"
    with zipfile.ZipFile(io.BytesIO(z.content)) as zf:
        names = set(zf.namelist())
        assert {"project.json", "scans.json", f"masks/{scan['name']}.png"} <= names
        entries = json.loads(zf.read("scans.json"))
        assert (
            entries[0]["label_version"] == 1 and entries[0]["file"] == f"masks/{scan['name']}.png"
        )
        assert zf.read(f"masks/{scan['name']}.png") == r.content
        meta = json.loads(zf.read("project.json"))
        assert meta["class_schema"]["name"] == "mangrove3d"


def test_project_crud_and_validation(client: TestClient, curator: Account, admin: Account) -> None:
    p = new_project(client, curator, description="first")
    assert p["schema_name"] == "mangrove3d" and p["shape"] == [135, 360] and p["scan_count"] == 0
    assert p["classes"][0] == {"id": 0, "name": "Void", "color": "#000000"}
    r = client.patch(
        f"/api/v1/projects/{p['id']}", json={"description": "second"}, headers=curator.headers
    )
    assert r.json()["description"] == "second" and r.json()["review_map"] == "mutual_info"
    r = client.patch(
        f"/api/v1/projects/{p['id']}", json={"review_map": "entropy"}, headers=curator.headers
    )
    assert r.json()["review_map"] == "entropy" and r.json()["description"] == "second"
    assert (
        client.get(f"/api/v1/projects/{p['id']}", headers=curator.headers).json()["review_map"]
        == "entropy"
    )
    r = client.patch(
        f"/api/v1/projects/{p['id']}", json={"review_map": "variance"}, headers=curator.headers
    )
    assert r.status_code == 422 and "entropy" in r.text
    made = new_project(client, curator, review_map="entropy")
    assert made["review_map"] == "entropy"
    for body, word in [
        ({"name": "x1", "schema_name": "nope"}, "schema"),
        ({"name": "x2", "stacks": ["XYZ"]}, "XYZ"),
        ({"name": "x3", "grid": {"step_h_deg": 0.7}}, "360"),
        ({"name": "x4", "grid": {"step_v_deg": 1e-9}}, "limit"),
        ({"name": "x5", "features": {"radius": -1}}, "radius"),
        ({"name": "x6", "class_schema": {"name": "s", "classes": [{"id": 0}]}}, "schema"),
    ]:
        r = client.post("/api/v1/projects", json=body, headers=curator.headers)
        assert r.status_code == 422, (body, r.text)
        assert word in r.text, (body, r.text)
    assert client.delete(f"/api/v1/projects/{p['id']}", headers=curator.headers).status_code == 403
    assert client.delete(f"/api/v1/projects/{p['id']}", headers=admin.headers).status_code == 204
    assert client.get(f"/api/v1/projects/{p['id']}", headers=admin.headers).status_code == 404


def test_thumbnail_and_annotation_events(
    client: TestClient, curator: Account, annotator: Account, synthetic_ply: Path
) -> None:
    scan = ingested(client, curator, synthetic_ply)
    sid = scan["id"]
    r = client.get(f"/api/v1/scans/{sid}/thumbnail.png?width=90", headers=annotator.headers)
    assert r.status_code == 200
    thumb = np.asarray(Image.open(io.BytesIO(r.content)))
    assert thumb.shape[1] == 90 and thumb.shape[2] == 3
    again = client.get(
        f"/api/v1/scans/{sid}/thumbnail.png?width=90",
        headers={**annotator.headers, "If-None-Match": r.headers["etag"]},
    )
    assert again.status_code == 304
    events = [
        {"tool": "brush", "pixels_changed": 120, "active_seconds": 3.5, "label_version": 1},
        {"tool": "look", "active_seconds": 20},
    ]
    posted = client.post(f"/api/v1/scans/{sid}/events", json=events, headers=annotator.headers)
    assert posted.status_code == 201, posted.text
    assert [e["tool"] for e in posted.json()] == ["brush", "look"]
    assert client.get(f"/api/v1/scans/{sid}/events", headers=annotator.headers).status_code == 403
    listed = client.get(f"/api/v1/scans/{sid}/events", headers=curator.headers).json()
    assert {e["tool"] for e in listed} >= {"brush", "look"}
    assert all(e["user_id"] == annotator.id for e in listed if e["tool"] in ("brush", "look"))
    bad = client.post(
        f"/api/v1/scans/{sid}/events",
        json=[{"tool": "x", "active_seconds": -1}],
        headers=annotator.headers,
    )
    assert bad.status_code == 422


def test_scan_names_that_sanitise_alike_keep_apart_in_the_archive(
    client: TestClient, curator: Account, synthetic_ply: Path, tmp_path: Path
) -> None:
    from tests.conftest import run_as_worker

    from .conftest import upload

    project = new_project(client, curator)
    state = client.app.state  # type: ignore[attr-defined]
    ids = {}
    for name in ("s 1", "s_1", "s(1)", "s_1-7"):
        (scan,) = upload(client, curator, int(project["id"]), synthetic_ply, name=name)  # type: ignore[arg-type]
        run_as_worker(state.settings, int(scan["ingest_job_id"]))  # type: ignore[arg-type]
        ids[name] = scan["id"]
    url = f"/api/v1/projects/{project['id']}/export/dataset.zip"
    archives = [client.get(url, headers=curator.headers) for _ in range(2)]
    listings = []
    for z in archives:
        assert z.status_code == 200
        with zipfile.ZipFile(io.BytesIO(z.content)) as zf:
            listings.append(sorted(n for n in zf.namelist() if n.startswith("masks/")))
            entries = {e["id"]: e["file"] for e in json.loads(zf.read("scans.json"))}
            zf.extractall(tmp_path / "out")
    assert listings[0] == listings[1]  # stable from one export to the next
    assert len(set(listings[0])) == 4 == len(list((tmp_path / "out" / "masks").iterdir()))
    assert entries[ids["s_1"]] == "masks/s_1.png"  # a safe name stays as it is
    assert entries[ids["s 1"]] == f"masks/s_1-{ids['s 1']}.png"
    assert entries[ids["s(1)"]] == f"masks/s_1-{ids['s(1)']}.png"
    assert entries[ids["s_1-7"]] == f"masks/s_1-7-{ids['s_1-7']}.png"
    r = client.get(f"/api/v1/scans/{ids['s 1']}/export/mask.png", headers=curator.headers)
    assert f'filename="s_1-{ids["s 1"]}.png"' in r.headers["content-disposition"]
