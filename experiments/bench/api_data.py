"""Data of ``spherelabel bench api``, prepared in-process before the server starts: annotator
accounts with API tokens, a project, ready scans at the paper's 540 × 1440 grid (synthetic feature
cubes with previews; ingest is not what is measured), a promoted model with a prediction per
scan, and a review queue."""

from __future__ import annotations

import hashlib
import io
import json
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

GRID = (540, 1440)
STACKS = {"IRZ": ["intensity", "range", "z_inv"], "N3": ["n3_r", "n3_g", "n3_b"],
          "CAP": ["curvature", "linearity", "planarity"]}  # fmt: skip


def png_bytes(image: np.ndarray) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(image)).save(buf, format="PNG", compress_level=1)
    return buf.getvalue()


def _synthetic_cube(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(9, H, W) float32 smooth maps in [0.01, 1] and the (H, W) bool valid mask (sky rows void)."""
    h, w = GRID
    rows, cols = np.mgrid[0:h, 0:w].astype(np.float32)
    chans = []
    for k in range(9):
        f = 0.5 + 0.45 * np.sin(cols / (37 + 11 * k) + k) * np.cos(rows / (23 + 7 * k))
        chans.append(np.clip(f + rng.normal(0, 0.01, (h, w)), 0.01, 1.0))
    valid = rows >= 40
    cube = np.stack(chans).astype(np.float32) * valid
    return cube, valid


def prepare(settings: Any, *, users: int, scans: int, seed: int = 0) -> dict[str, Any]:
    """Users with API tokens, a project, ready scans with artefacts, a prediction, a queue."""
    from server.db import MemberRole, Project, ProjectMember, Role, Scan, ScanStatus
    from server.db.migrate import upgrade
    from server.db.session import Database
    from server.schemas.review import NewItem
    from server.services import artefacts as artefacts_service
    from server.services import models as models_service
    from server.services import predictions as predictions_service
    from server.services import review as review_service
    from server.services import users as users_service
    from server.storage import Storage
    from spherelabel.render import render_map, render_stack
    from spherelabel.schemas import load_schema

    rng = np.random.default_rng(seed)
    db = Database.from_settings(settings)
    storage = Storage(settings.data_dir)
    upgrade(db.engine)
    tokens, user_ids = [], []
    with db.session_factory() as session:
        for i in range(users):
            user = users_service.create_user(
                session, name=f"annotator{i:02d}", role=Role.annotator, password=None
            )
            user_ids.append(user.id)
            tokens.append(
                users_service.create_api_token(
                    session, settings, user=user, name="bench", expires_days=1
                )[0]
            )
        schema = load_schema()
        project = Project(
            name="bench",
            class_schema=schema.model_dump(mode="json"),
            grid={"step_v_deg": 0.25, "step_h_deg": 0.25},
            features={},
            maps={"params": {}, "stacks": list(STACKS)},
        )
        session.add(project)
        session.flush()
        session.add_all(
            ProjectMember(project_id=project.id, user_id=uid, role=MemberRole.annotator)
            for uid in user_ids
        )
        session.commit()
        cube, valid = _synthetic_cube(rng)
        channels = [c for group in STACKS.values() for c in group]
        winner = np.where(valid, np.arange(valid.size).reshape(GRID), -1).astype(np.int64)
        manifest = {"channels": channels, "groups": STACKS, "stacks": {k: [k] for k in STACKS}}
        scan_ids = []
        for k in range(scans):
            scan = Scan(
                project_id=project.id,
                name=f"scan{k}",
                source_name="synthetic.npz",
                source_format="npz",
                source_sha256=hashlib.sha256(f"bench{k}".encode()).hexdigest(),
                source_bytes=0,
                status=ScanStatus.ready,
                height=GRID[0],
                width=GRID[1],
                stats={},
            )
            session.add(scan)
            session.flush()
            arts = [
                artefacts_service.store_array(storage, cube, scan_id=scan.id, name="cube.npy"),
                artefacts_service.store_array(storage, winner, scan_id=scan.id, name="winner.npy"),
            ]
            with tempfile.TemporaryDirectory(dir=storage.tmp_dir) as tmp:
                files = {"manifest.json": json.dumps(manifest).encode()}
                for name, group in STACKS.items():
                    idx = [channels.index(c) for c in group]
                    files[f"previews/{name}.png"] = png_bytes(render_stack(cube[idx], valid))
                for i, name in enumerate(channels):
                    files[f"previews/{name}.png"] = png_bytes(render_map(cube[i], valid))
                for name, data in files.items():
                    path = Path(tmp) / name.replace("/", "_")
                    path.write_bytes(data)
                    arts.append(
                        artefacts_service.store_file(storage, path, scan_id=scan.id, name=name)
                    )
            session.add_all(arts)
            session.commit()
            scan_ids.append(scan.id)
        mv = models_service.register_model_version(
            session, project_id=project.id, members=[{"name": "bench"}]
        )
        models_service.promote(session, model_id=mv.id)
        h, w = GRID
        for sid in scan_ids:
            predictions_service.record_prediction(
                session,
                storage,
                scan_id=sid,
                model_version_id=mv.id,
                maps={
                    "pseudo_label": rng.integers(1, 6, GRID).astype(np.uint8),
                    "confidence": rng.random(GRID, dtype=np.float32),
                    "mutual_info": (rng.random(GRID, dtype=np.float32) * 0.5),
                },
            )
            items = [
                NewItem.model_validate(
                    {
                        "region": {"row0": r, "col0": c, "row1": r + 64, "col1": c + 64},
                        "score": float(rng.random()),
                    }
                )
                for r in range(40, h - 64, 100)
                for c in range(0, w, 160)
            ]
            review_service.add_items(
                session, storage, scan_id=sid, model_version_id=mv.id, items=items
            )
        project_id = project.id
    db.dispose()
    return {"tokens": tokens, "project_id": project_id, "scan_ids": scan_ids}


def copy_previews(settings: Any, scan_id: int, target: Path) -> None:
    """The scan's layer PNGs (previews and rendered cache files) for the anchor server."""
    for path in (settings.data_dir / "cache").glob("*.png"):
        (target / path.name).write_bytes(path.read_bytes())
    from server.db import Artefact
    from server.db.session import Database
    from server.storage import Storage

    db = Database.from_settings(settings)
    storage = Storage(settings.data_dir)
    import sqlalchemy as sa

    with db.session_factory() as session:
        for art in session.scalars(
            sa.select(Artefact).where(Artefact.scan_id == scan_id, Artefact.name.like("previews/%"))
        ):
            (target / Path(art.name).name).write_bytes(storage.read_bytes(art.sha256))
    db.dispose()
