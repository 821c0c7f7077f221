"""``spherelabel demo`` end to end through a real server and worker, then a second run that
reuses everything: from the shipped checkpoint (2 scans on its 0.5° grid: scans -> ingest ->
seeds -> import + promote -> predict -> review queue), and on a tiny setting the checkpoint does
not fit (1° grid: the server refuses it, two tiny members are trained on the seeds instead)."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import sqlalchemy as sa
from PIL import Image

from app.demo import DEMO_CHECKPOINT
from server.db import (
    Job,
    JobType,
    LabelSource,
    LabelVersion,
    ModelVersion,
    Prediction,
    ReviewItem,
    Scan,
)
from server.db.session import Database
from server.services import artefacts as artefacts_service
from server.services import labels as labels_service
from server.settings import Settings
from server.storage import Storage
from spherelabel.scan import UNLABELLED

pytestmark = pytest.mark.slow


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


TINY = ("--step", "1.0", "--epochs", "1", "--members", "unet_tiny,unet_tiny")


def _demo(root: Path, *options: str) -> dict:
    argv = [
        sys.executable, "-m", "app.main", "demo", "--dir", str(root), "--scans", "2", *options,
        "--no-real", "--no-serve", "--port", str(_free_port()),
        "--viewer-port", str(_free_port()),
    ]  # fmt: skip
    env = {**os.environ, "SPHERELABEL_WORKER_REVIEW__MIN_AREA": "4", "OMP_NUM_THREADS": "1"}
    done = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "login demo / spherelabel-demo" in done.stdout
    summary = dict(json.loads((root / "demo.json").read_text()))
    summary["stdout"] = done.stdout
    return summary


def test_demo_from_the_shipped_checkpoint_then_reuse(tmp_path: Path) -> None:
    root = tmp_path / "demo"
    first = _demo(root)
    assert first["model_source"] == "checkpoint" and first["model_version"] == 1
    assert first["review_items_open"] > 0
    settings = Settings(data_dir=root / "app")
    db = Database.from_settings(settings)
    try:
        with db.session_factory() as session:
            (version,) = session.scalars(sa.select(ModelVersion))
            assert version.status.value == "active" and version.job_id is None
            assert version.metrics["imported"] and version.metrics["val_miou"] > 0.5
            names = [m["name"] for m in version.members]
            shipped = sorted(DEMO_CHECKPOINT.glob("*.pt"))
            assert [m["imported_from"] for m in version.members] == [p.name for p in shipped]
            assert len(names) == len(shipped) >= 2
            scans = list(session.scalars(sa.select(Scan)))
            preds = session.scalars(
                sa.select(Prediction.scan_id).where(Prediction.model_version_id == version.id)
            ).all()
            assert sorted(preds) == sorted(s.id for s in scans)  # seeds cover a sliver of each
            assert session.scalar(sa.select(sa.func.count()).select_from(Job)
                                  .where(Job.type == JobType.train)) == 0  # fmt: skip
    finally:
        db.dispose()
    second = _demo(root)  # reuses every step: no second import
    assert second["model_version"] == 1 and second["model_source"] == "checkpoint"
    work = sum(v for k, v in second["steps_s"].items() if k != "server and worker up")
    assert work < 30, second["steps_s"]


def test_demo_trains_when_the_checkpoint_does_not_fit_then_reuse(tmp_path: Path) -> None:
    root = tmp_path / "demo"
    first = _demo(root, *TINY)
    assert "the shipped checkpoint does not fit" in first["stdout"]
    assert "grid step_v_deg is 0.5 in the checkpoint, 1.0 in the project" in first["stdout"]
    assert first["model_source"] == "trained"
    assert first["model_version"] == 1 and first["review_items_open"] > 0

    settings = Settings(data_dir=root / "app")
    db, storage = Database.from_settings(settings), Storage(settings.data_dir)
    try:
        with db.session_factory() as session:
            scans = list(session.scalars(sa.select(Scan)))
            assert len(scans) == 2
            versions = list(session.scalars(sa.select(ModelVersion)))
            assert [v.status.value for v in versions] == ["active"]
            preds = session.scalars(sa.select(Prediction.scan_id)).all()
            assert sorted(preds) == sorted(s.id for s in scans)
            items = session.scalar(sa.select(sa.func.count()).select_from(ReviewItem))
            assert items is not None and items > 0
            for scan in scans:
                head = labels_service.head(session, scan)
                assert head is not None and head.source is LabelSource.seed and head.version == 1
                seed = labels_service.load_mask(storage, head)
                # the ground truth is a layer, never a label version a revert could bring back
                imported = session.scalar(
                    sa.select(LabelVersion).where(
                        LabelVersion.scan_id == scan.id,
                        LabelVersion.source == LabelSource.imported,
                    )
                )
                assert imported is None
                truth_sha = artefacts_service.scan_blobs(session, scan_id=scan.id)["labels.png"]
                truth = np.asarray(Image.open(storage.path(truth_sha)))
                seeded = (seed != UNLABELLED) & (truth != 0)
                # sparse seeds that agree with the ground truth, not the ground truth itself
                assert 0 < seeded.sum() < 0.2 * np.count_nonzero(truth != 0)
                assert np.array_equal(seed[seeded], truth[seeded])
    finally:
        db.dispose()
    viewer = root / "viewer"
    assert sorted(p.name for p in (viewer / "data").iterdir()) == sorted(first["scans"])
    assert (viewer / "predictions" / first["scans"][0] / "mutual_info.npy").is_file()

    second = _demo(root, *TINY)  # reuses every step: no new seeds, no new training
    assert second["model_version"] == 1
    steps = second["steps_s"]
    work = sum(v for k, v in steps.items() if k != "server and worker up")
    assert work < 30, steps
