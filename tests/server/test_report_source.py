"""``spherelabel report --project NAME``: a real project in a temporary SQLite data dir, built
through the services and the ingest worker, reported from the database and the storage."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
import sqlalchemy as sa
from PIL import Image

from app.main import main
from server.db import Job, JobType, LabelSource, Role, Scan
from server.db.migrate import upgrade
from server.db.session import Database
from server.schemas.events import EventCreate
from server.schemas.projects import ProjectCreate
from server.services import events as events_service
from server.services import labels as labels_service
from server.services import models as models_service
from server.services import predictions as predictions_service
from server.services import projects as projects_service
from server.services import scans as scans_service
from server.services import users as users_service
from server.settings import Settings
from server.storage import Storage
from tests.conftest import run_as_worker

from .conftest import TEST_FEATURES, TEST_GRID, TEST_STACKS, toy_scan

PROJECT = "report-demo"


@pytest.fixture(autouse=True)
def _no_server_env(monkeypatch: pytest.MonkeyPatch) -> None:
    for key in [k for k in os.environ if k.startswith("SPHERELABEL_")]:
        monkeypatch.delenv(key)


def _settings(data: Path) -> Settings:
    return Settings(_env_file=None, data_dir=data, secret_key="test")


def _project(session: sa.orm.Session, user: object, name: str) -> int:
    body = ProjectCreate(name=name, grid=TEST_GRID, features=TEST_FEATURES, stacks=TEST_STACKS)
    return projects_service.create_project(session, body=body, user=user).id  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def project(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, int]:
    """A data dir with project PROJECT: one ingested labelled scan (v1 imported ground truth),
    a manual v2 by alice (an event), a refined v3, an active model with its prediction, and an
    event of bob's; plus an empty project ``empty`` with no scan. Returns the data dir and the
    labelled pixels of v2."""
    from spherelabel.io import write_scan

    root = tmp_path_factory.mktemp("report_project")
    ply = write_scan(toy_scan(step_deg=1.0), root / "plot.ply")
    settings = _settings(root / "data")
    db = Database.from_settings(settings)
    upgrade(db.engine)
    storage = Storage(settings.data_dir)
    with db.session_factory() as session:
        alice = users_service.create_user(session, name="alice", role=Role.curator, password=None)
        bob = users_service.create_user(session, name="bob", role=Role.annotator, password=None)
        project_id = _project(session, alice, PROJECT)
        _project(session, alice, "empty")
        writer = storage.writer()
        writer.write(ply.read_bytes())
        (scan,) = scans_service.register_file(
            session,
            storage,
            settings,
            project_id=project_id,
            writer=writer,
            filename="plot.ply",
            name="plot",
            user=alice,
        )
        job_id = session.scalar(sa.select(Job.id).where(Job.type == JobType.ingest))
    assert job_id is not None
    run_as_worker(settings, job_id)
    with db.session_factory() as session:
        ready = session.get(Scan, scan.id)
        assert ready is not None and ready.status == "ready", ready and ready.error
        scan = ready
        assert scan.head_version == 1  # the ground truth of the file
        truth = labels_service.load_mask(storage, labels_service.head(session, scan))  # type: ignore[arg-type]
        painted = truth.copy()
        painted[truth == 3] = 255  # alice unlabels the canopy: v2 is what the report scores
        labels_service.save_version(
            session,
            storage,
            scan=scan,
            base_version=1,
            mask=painted,
            verified=None,
            author_id=alice.id,
            source=LabelSource.manual,
            edit=labels_service.Edit(tool="brush", active_seconds=90.0),
        )
        refined = painted.copy()
        refined[truth == 3] = 3
        labels_service.save_version(
            session,
            storage,
            scan=scan,
            base_version=2,
            mask=refined,
            verified=None,
            author_id=None,
            source=LabelSource.refined,
        )
        events_service.add_events(
            session,
            scan_id=scan.id,
            user=bob,
            events=[EventCreate(tool="lasso", pixels_changed=321, active_seconds=30.0)],
        )
        model = models_service.register_model_version(
            session, project_id=project_id, members=[{"name": "unet_tiny"}]
        )
        models_service.promote(session, model_id=model.id)
        rng = np.random.default_rng(0)
        pseudo = np.where(rng.random(truth.shape) < 0.1, 1, truth).astype(np.uint8)
        wrong = (pseudo != truth).astype(np.float32)
        predictions_service.record_prediction(
            session,
            storage,
            scan_id=scan.id,
            model_version_id=model.id,
            maps={
                "pseudo_label": pseudo,
                "mutual_info": (0.3 * wrong + 0.1 * rng.random(truth.shape)).astype(np.float32),
                "entropy": (0.5 * wrong + 0.2 * rng.random(truth.shape)).astype(np.float32),
                "confidence": (0.95 - 0.4 * wrong).astype(np.float32),
            },
        )
        labelled = int(((painted != 255) & (truth != 0)).sum())  # Void (0) is where no point is
    db.dispose()
    return settings.data_dir, labelled


@pytest.fixture(scope="module")
def data_dir(project: tuple[Path, int]) -> Path:
    return project[0]


@pytest.fixture(scope="module")
def report(data_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("report_out")
    args = ["report", "--project", PROJECT, "--data-dir", str(data_dir), "--out", str(out)]
    assert main([*args, "--roughness-neighbours", "20"]) == 0
    return out


def test_project_report_has_every_section(report: Path, project: tuple[Path, int]) -> None:
    page = (report / "index.html").read_text(encoding="utf-8")
    assert f"project {PROJECT}" in page and "pass --" not in page
    figures = ["confusion", "pr_curve", "calibration", "effort", "refinement_histogram"]
    figures += ["class_counts", "density_range_height", "roughness", "correlation"]
    for png in figures:
        path = report / "img" / f"{png}.png"
        assert path.is_file(), png
        with Image.open(path) as img:
            img.verify()
    numbers = json.loads((report / "report.json").read_text())
    assert numbers["inputs"]["project"] == PROJECT and "missing" not in numbers["inputs"]
    (scan,) = numbers["overview"]["scans"]
    assert scan["scan"] == "plot" and scan["points"] > 10_000
    # the truth is v2 (the canopy unlabelled), not the refined v3 nor the imported v1
    assert scan["labelled_pixels"] == project[1] < scan["pixels_with_points"]
    assert numbers["refinement"], "the refined label version is reported"
    assert numbers["dataset"]["roughness"], "roughness per class from the stored scan file"


def test_effort_rows_per_annotator(report: Path) -> None:
    numbers = json.loads((report / "report.json").read_text())["effort"]
    users = {row["user"]: row for row in numbers["per_user"]}
    assert set(users) == {"alice", "bob"}
    assert users["bob"]["pixels"] == 321 and users["bob"]["active_s"] == 30.0
    assert users["alice"]["active_s"] == 90.0 and users["alice"]["pixels"] > 0
    assert [row["scan"] for row in numbers["per_scan"]] == ["plot"]
    page = (report / "index.html").read_text(encoding="utf-8")
    assert "<td>alice</td>" in page and "<td>bob</td>" in page


def test_unknown_and_empty_projects_exit_2(
    data_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    base = ["report", "--data-dir", str(data_dir), "--out", str(tmp_path / "r")]
    assert main([*base, "--project", "nope"]) == 2
    assert main([*base, "--project", "empty"]) == 2
    assert main(["report", "--project", PROJECT, "--data-dir", str(tmp_path), "--out", "x"]) == 2
    assert main([*base, "--project", PROJECT, "--pred", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 4, err
    assert "no project named 'nope'" in err[0] and PROJECT in err[0]
    assert "no ready scan" in err[1]
    assert "no SphereLabel database" in err[2]
    assert "go with --data" in err[3]


def test_a_project_without_model_or_events_says_what_is_missing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Only an ingested scan without ground truth: the report renders and names what is missing."""
    from spherelabel.io import write_scan

    scan_file = toy_scan(step_deg=1.5)
    scan_file.labels = None
    ply = write_scan(scan_file, tmp_path / "bare.ply")
    settings = _settings(tmp_path / "data")
    db = Database.from_settings(settings)
    upgrade(db.engine)
    storage = Storage(settings.data_dir)
    with db.session_factory() as session:
        carol = users_service.create_user(session, name="carol", role=Role.curator, password=None)
        project_id = _project(session, carol, "bare")
        writer = storage.writer()
        writer.write(ply.read_bytes())
        scans_service.register_file(
            session,
            storage,
            settings,
            project_id=project_id,
            writer=writer,
            filename="bare.ply",
            name=None,
            user=carol,
        )
        job_id = session.scalar(sa.select(Job.id).where(Job.type == JobType.ingest))
    assert job_id is not None
    run_as_worker(settings, job_id)
    db.dispose()
    out = tmp_path / "out"
    args = ["report", "--project", "bare", "--data-dir", str(settings.data_dir), "--out", str(out)]
    assert main([*args, "--no-roughness"]) == 0
    page = (out / "index.html").read_text(encoding="utf-8")
    assert "no label versions" in page and "no active model version" in page
    assert "nobody has saved an edit" in page
    assert (
        "no annotation events" in json.loads((out / "report.json").read_text())["inputs"]["missing"]
    )
