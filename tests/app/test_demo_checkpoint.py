"""The demo's shipped starting ensemble (``models/pretrained/demo``) and the command that builds
it (``spherelabel demo-checkpoint``)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from app.demo import DEFAULT_SCANS, DEMO_CHECKPOINT, DemoSettings
from contracts.member_file import read_member_file
from server.db import Project
from server.schemas.projects import ProjectCreate
from server.services.model_import import mismatch
from spherelabel.schemas import load_schema


def demo_project() -> Project:
    """The demo project as ``DemoClient.ensure_project`` creates it (unsaved)."""
    settings = DemoSettings()
    body = ProjectCreate(
        name=settings.project,
        schema_name="mangrove3d",
        grid={"step_v_deg": settings.step_deg, "step_h_deg": settings.step_deg},  # type: ignore[arg-type]
        stacks=list(settings.stacks),
    )
    return Project(
        name=body.name,
        class_schema=load_schema(body.schema_name).model_dump(mode="json"),
        grid=body.grid.model_dump(mode="json"),
        maps={"params": body.maps.model_dump(mode="json"), "stacks": list(settings.stacks)},
    )


def test_the_shipped_checkpoint_fits_the_demo_project_and_its_budget() -> None:
    files = sorted(DEMO_CHECKPOINT.glob("*.pt"))
    assert len(files) >= 2  # an ensemble: its members' disagreement ranks the review queue
    assert sum(f.stat().st_size for f in files) < 30 * 2**20
    project = demo_project()
    for f in files:
        member = read_member_file(f)
        assert mismatch(project, member.meta) is None, f.name
        assert {t.storage for t in member.tensors.values()} >= {"HalfStorage"}
        recipe = member.meta.metrics["ensemble"]["recipe"]
        # trained on scans the demo never predicts: its own are seeds 0..DEFAULT_SCANS-1
        assert min(recipe["train_seeds"] + recipe["val_seeds"]) >= DEFAULT_SCANS
        assert member.meta.metrics["ensemble"]["val"]["miou_no_void"] > 0.7


@pytest.mark.slow
def test_the_command_builds_float16_members_with_their_recipe(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    argv = [
        sys.executable, "-m", "app.main", "demo-checkpoint", "--out", str(out), "--scans", "1",
        "--val-scans", "1", "--epochs", "1", "--members", "unet_tiny",
    ]  # fmt: skip
    done = subprocess.run(
        argv,
        capture_output=True,
        text=True,
        timeout=600,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert "unet_tiny epoch 1/1" in done.stdout and "with float16 weights" in done.stdout
    (path,) = sorted(out.glob("*.pt"))
    assert path.name == "0_unet_tiny.pt"
    member = read_member_file(path)
    assert mismatch(demo_project(), member.meta) is None
    ensemble = member.meta.metrics["ensemble"]
    assert ensemble["recipe"]["train_seeds"] == [100] and ensemble["recipe"]["val_seeds"] == [101]
    assert ensemble["val"]["miou_no_void"] == pytest.approx(ensemble["val_miou_float32"], abs=0.02)
    assert [s["name"] for s in member.meta.model_extra["trained_on"]] == ["mangrove_100"]  # type: ignore[index]
