"""Labels with the file's own ids through the upload: mapped by the project schema's
``source_map``; ids the schema lacks keep the geometry and say why."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
from fastapi.testclient import TestClient

from .conftest import Account, new_project, toy_scan
from .test_upload_real_scans import detail, post_file, run_job


def foreign_ply(tmp_path: Path) -> Path:
    """The toy scan as another program writes it: label ids 15/25/35, no SphereLabel header."""
    from plyfile import PlyData, PlyElement

    toy = toy_scan()
    assert toy.labels is not None and toy.intensity is not None
    table = np.empty(len(toy), dtype=[("x", "f4"), ("y", "f4"), ("z", "f4"), ("intensity", "f4"),
                                      ("class", "u1")])  # fmt: skip
    for i, axis in enumerate("xyz"):
        table[axis] = toy.xyz[:, i]
    table["intensity"], table["class"] = toy.intensity, toy.labels * 10 + 5
    path = tmp_path / "foreign.ply"
    element = PlyElement.describe(table, "vertex")
    PlyData([element], comments=["exported by a lab tool"]).write(str(path))
    return path


def ingested(client: TestClient, curator: Account, project: dict[str, object], path: Path) -> dict:
    r = post_file(client, curator, project["id"], path.name, path.read_bytes())
    assert r.status_code == 201, r.text  # type: ignore[attr-defined]
    (scan,) = r.json()  # type: ignore[attr-defined]
    run_job(client, scan["ingest_job_id"])
    got = detail(client, curator, scan["id"])
    assert got["status"] == "ready", got["error"]
    return got


def test_foreign_label_ids_are_mapped_by_the_projects_source_map(
    client: TestClient, curator: Account, tmp_path: Path
) -> None:
    from PIL import Image

    from spherelabel.schemas import load_schema

    schema = load_schema("mangrove3d").model_dump(mode="json")
    schema |= {"name": "mangrove-foreign", "source_map": {"15": 1, "25": 2, "35": 3}}
    project = new_project(client, curator, class_schema=schema)
    got = ingested(client, curator, project, foreign_ply(tmp_path))
    assert not [n for n in got["stats"]["ingest"]["notes"] if "labels not imported" in n]
    assert got["head_version"] == 1  # the mapped labels are version 1
    mask = client.get(f"/api/v1/scans/{got['id']}/labels", headers=curator.headers)
    assert mask.status_code == 200
    ids = set(np.unique(np.asarray(Image.open(io.BytesIO(mask.content)))).tolist())
    assert ids <= {1, 2, 3, 255} and {1, 2, 3} <= ids


def test_ids_the_schema_lacks_keep_the_geometry_and_say_why(
    client: TestClient, curator: Account, tmp_path: Path
) -> None:
    project = new_project(client, curator)  # mangrove3d, no source_map
    got = ingested(client, curator, project, foreign_ply(tmp_path))
    assert got["head_version"] == 0
    (note,) = [n for n in got["stats"]["ingest"]["notes"] if "labels not imported" in n]
    assert "[15, 25, 35]" in note and "points hold them" in note
