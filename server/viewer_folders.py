"""The 3D viewer's folders for one project, from the server's database and blob store.

``spherelabel viewer`` reads projected-scan folders (``spherelabel project`` output), current masks
``<scan>.png`` and prediction folders ``<scan>/pseudo_label.png, mutual_info.npy, …``. A deployment
keeps its scans in the database and the content-addressed store instead, so this writes those
folders from them: each ready scan's ingest artefacts and its source file are *linked* (no second
projection, no copy), the current label mask and the active model version's prediction are
written out. The folders are a snapshot: run it again to refresh them.

Layout: ``OUT/data/<scan>/`` (manifest.json, cube.npy, …), ``OUT/masks/<scan>.png``,
``OUT/predictions/<scan>/``, ``OUT/sources/<sha256[:16]>/<source file name>``.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import sqlalchemy as sa
from sqlalchemy.orm import Session

from spherelabel.errors import ConfigError
from spherelabel.projected import MANIFEST

from .db import ModelStatus, ModelVersion, Prediction, Project, Scan, ScanStatus
from .db.session import Database
from .services import artefacts as artefacts_service
from .services import labels as labels_service
from .settings import Settings
from .storage import Storage

UNCERTAINTY = ("mutual_info", "entropy", "expected_entropy", "confidence")


def _link(target: Path, link: Path) -> None:
    """Point ``link`` at ``target`` (replacing a different link or file)."""
    link.parent.mkdir(parents=True, exist_ok=True)
    if link.is_symlink() and Path(os.readlink(link)) == target:
        return
    if link.is_symlink() or link.exists():
        link.unlink()
    link.symlink_to(target)


def _write_if_changed(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    if not path.is_file() or path.read_bytes() != data:
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_bytes(data)
        tmp.replace(path)  # the viewer never reads a half-written file


class ProjectMissing(ConfigError):
    """The project (or the whole database) does not exist yet: worth waiting for."""


def find_project(session: Session, project: str) -> Project:
    """A project by name or id; ProjectMissing naming the existing ones otherwise."""
    row = session.scalar(sa.select(Project).where(Project.name == project))
    if row is None and project.isdigit():
        row = session.get(Project, int(project))
    if row is None:
        names = ", ".join(session.scalars(sa.select(Project.name).order_by(Project.name)))
        raise ProjectMissing(f"no project {project!r}", hint=f"projects: {names or 'none yet'}")
    return row


def write_viewer_folders(settings: Settings, project: str, out: Path) -> list[str]:
    """Write the viewer's folders of ``project`` (name or id) under ``out``; returns scan names."""
    from spherelabel.render import write_png

    if settings.database_missing:
        raise ProjectMissing("no SphereLabel database in the data dir", path=settings.data_dir)
    db, storage = Database.from_settings(settings), Storage(settings.data_dir)
    names: list[str] = []
    try:
        with db.session_factory() as session:
            row = find_project(session, project)
            active = session.scalar(
                sa.select(ModelVersion.id).where(
                    ModelVersion.project_id == row.id, ModelVersion.status == ModelStatus.active
                )
            )
            scans = session.scalars(
                sa.select(Scan)
                .where(Scan.project_id == row.id, Scan.status == ScanStatus.ready)
                .order_by(Scan.name)
            )
            for scan in scans:
                name = scan.name.replace("/", "_")
                arts = artefacts_service.scan_blobs(session, scan_id=scan.id)
                if MANIFEST not in arts:
                    continue
                folder = out / "data" / name
                for art, sha in arts.items():
                    if art != MANIFEST:
                        _link(storage.path(sha), folder / art)
                source = out / "sources" / scan.source_sha256[:16] / scan.source_name
                _link(storage.path(scan.source_sha256), source)  # readers look at the suffix
                manifest = json.loads(storage.read_bytes(arts[MANIFEST]))
                manifest.setdefault("source", {})["file"] = str(source.absolute())
                _write_if_changed(folder / MANIFEST, json.dumps(manifest, indent=1).encode())
                head = labels_service.head(session, scan)
                if head is not None:
                    mask = labels_service.load_mask(storage, head)
                    (out / "masks").mkdir(parents=True, exist_ok=True)
                    write_png(out / "masks" / f"{name}.png", mask)
                if active is not None:
                    _write_prediction(session, storage, scan.id, active, out / "predictions" / name)
                names.append(name)
    finally:
        db.dispose()
    return names


def _write_prediction(
    session: Session, storage: Storage, scan_id: int, model_version_id: int, folder: Path
) -> None:
    from spherelabel.render import write_png

    prediction = session.scalar(
        sa.select(Prediction.id).where(
            Prediction.scan_id == scan_id, Prediction.model_version_id == model_version_id
        )
    )
    if prediction is None:
        return
    arts = artefacts_service.prediction_artefacts(session, prediction_id=prediction)
    if "pseudo_label" not in arts:
        return
    folder.mkdir(parents=True, exist_ok=True)
    write_png(folder / "pseudo_label.png", storage.load_array(arts["pseudo_label"].sha256))
    for name in UNCERTAINTY:
        if name in arts:
            _link(storage.path(arts[name].sha256), folder / f"{name}.npy")
