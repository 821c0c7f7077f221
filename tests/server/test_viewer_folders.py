"""`spherelabel viewer-folders`: a project's stored scans as the 3D viewer's folders."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from server.settings import Settings
from server.viewer_folders import write_viewer_folders
from spherelabel.errors import ConfigError
from spherelabel.viewer.source import FolderSource

from .conftest import Account, ingested


def test_the_viewer_reads_a_projects_stored_scans(
    client: TestClient, curator: Account, synthetic_ply: Path, settings: Settings, tmp_path: Path
) -> None:
    detail = ingested(client, curator, synthetic_ply)
    project = client.get(f"/api/v1/projects/{detail['project_id']}", headers=curator.headers)
    name = str(project.json()["name"])
    out = tmp_path / "viewer"
    assert write_viewer_folders(settings, name, out) == [detail["name"]]
    assert write_viewer_folders(settings, name, out) == [detail["name"]]  # a refresh is idempotent
    source = FolderSource(out / "data", masks_dir=out / "masks")
    (scan_name,) = source.scans()
    view = source.load(scan_name)
    assert len(view.xyz) > 0 and view.winner.shape == tuple(project.json()["shape"])
    assert {"ground truth", "current labels"} <= set(view.label_layers)
    current = view.labels("current labels")
    truth = view.labels("ground truth")
    labelled = current != 255
    # version 1 is the file's ground truth, so the back-projected mask agrees where it labels
    assert labelled.mean() > 0.5 and (current[labelled] == truth[labelled]).mean() > 0.9
    assert view.pixel_image("current labels").shape[:2] == view.winner.shape


def test_unknown_project_is_a_clear_error(settings: Settings, tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="no project 'nope'"):
        write_viewer_folders(settings, "nope", tmp_path)


def test_cli_without_a_database_exits_2(tmp_path: Path) -> None:
    env = {**os.environ, "SPHERELABEL_DATA_DIR": str(tmp_path)}
    env.pop("SPHERELABEL_DATABASE_URL", None)
    r = subprocess.run(
        [sys.executable, "-m", "app.main", "viewer-folders", "--project", "x",
         "--out", str(tmp_path / "v")],
        capture_output=True, text=True, env=env, stdin=subprocess.DEVNULL,
    )  # fmt: skip
    assert r.returncode == 2 and "no SphereLabel database" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_cli_waits_for_the_project_to_be_created(tmp_path: Path) -> None:
    """Compose starts viewer-folders before anyone made the project: --wait-s polls for it."""
    from server.db import Project
    from server.db.migrate import upgrade
    from server.db.session import Database
    from spherelabel.schemas import load_schema

    env = {**os.environ, "SPHERELABEL_DATA_DIR": str(tmp_path / "data")}
    env.pop("SPHERELABEL_DATABASE_URL", None)
    proc = subprocess.Popen(
        [sys.executable, "-m", "app.main", "viewer-folders", "--project", "later",
         "--out", str(tmp_path / "v"), "--wait-s", "120"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
        stdin=subprocess.DEVNULL,
    )  # fmt: skip
    assert proc.stderr is not None
    assert "waiting up to 120 s" in proc.stderr.readline()  # no database yet
    settings = Settings(_env_file=None, data_dir=tmp_path / "data")  # type: ignore[call-arg]
    db = Database.from_settings(settings)
    upgrade(db.engine)
    with db.session_factory() as session:
        session.add(
            Project(
                name="later",
                class_schema=load_schema().model_dump(mode="json"),
                grid={"step_v_deg": 1.0, "step_h_deg": 1.0},
                features={},
                maps={},
            )
        )
        session.commit()
    db.dispose()
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    assert out.startswith("0 scan(s) under")
