"""Exports: a scan's mask as a PNG named after the scan, a project's dataset as a zip archive.

Point-cloud exports (labelled PLY/LAS) are ``export`` jobs: they need the cloud and back-projection,
which is worker work.
"""

from __future__ import annotations

import json
import re
import zipfile
from pathlib import Path
from typing import Any

import sqlalchemy as sa
from sqlalchemy.orm import Session

from ..db import LabelVersion, Project, Scan
from ..storage import Storage
from . import label_files
from . import labels as labels_service
from . import projects as projects_service

_UNSAFE = re.compile(r"[^A-Za-z0-9._-]+")


def safe_name(name: str) -> str:
    """A file-system-safe version of a name (``plot/scan0`` -> ``plot_scan0``)."""
    return _UNSAFE.sub("_", name).strip("._") or "export"


_ID_SUFFIX = re.compile(r"-\d+$")


def export_name(scan: Scan) -> str:
    """The scan's file name in exports, unique within its project and the same in every export.

    A name that is already file-safe is used as is (scan names are unique per project). Any
    other gets its id appended after sanitising ("s 1" -> ``s_1-12``, "s(1)" -> ``s_1-13``),
    as does a safe name that itself ends like ``-<digits>``, so no two scans can meet.
    """
    safe = safe_name(scan.name)
    if safe == scan.name and not _ID_SUFFIX.search(safe):
        return safe
    return f"{safe}-{scan.id}"


def mask_file(
    session: Session, storage: Storage, *, scan: Scan, version: int | None
) -> tuple[Path, str, str]:
    """(PNG path, ETag, download name) of the scan's mask at ``version`` (None = current)."""
    if version is None:
        path, tag, _ = labels_service.current_mask_file(session, storage, scan)
    else:
        row = labels_service.get_version(session, scan_id=scan.id, version=version)
        path, tag = storage.path(row.mask_sha256), label_files.etag(row.version, row.mask_sha256)
    return path, tag, f"{export_name(scan)}.png"


def dataset_archive(session: Session, storage: Storage, *, project: Project, target: Path) -> Path:
    """Write ``target`` (zip): project.json (schema, parameters), scans.json (versions, hashes,
    progress), masks/<scan>.png and verified/<scan>.png at each scan's current version."""
    scans = list(
        session.scalars(sa.select(Scan).where(Scan.project_id == project.id).order_by(Scan.id))
    )
    heads = {
        (v.scan_id, v.version): v
        for v in session.scalars(
            sa.select(LabelVersion).where(
                LabelVersion.scan_id.in_([s.id for s in scans]),
            )
        )
    }
    schema = projects_service.class_schema(project)
    entries: list[dict[str, Any]] = []
    with zipfile.ZipFile(target, "w", compression=zipfile.ZIP_STORED) as zf:  # PNGs: compressed
        for scan in scans:
            name = export_name(scan)
            row = heads.get((scan.id, scan.head_version))
            entry: dict[str, Any] = {
                "id": scan.id,
                "name": scan.name,
                "file": None,
                "status": scan.status.value,
                "source_name": scan.source_name,
                "source_sha256": scan.source_sha256,
                "label_version": scan.head_version,
                "labelled_pct": round(100 * scan.labelled_fraction, 3),
                "verified_pct": round(100 * scan.verified_fraction, 3),
            }
            if row is not None:
                zf.write(storage.path(row.mask_sha256), f"masks/{name}.png")
                entry.update(file=f"masks/{name}.png", mask_sha256=row.mask_sha256)
                if row.verified_sha256:
                    zf.write(storage.path(row.verified_sha256), f"verified/{name}.png")
                    entry["verified_file"] = f"verified/{name}.png"
            entries.append(entry)
        meta = {
            "project": project.name,
            "description": project.description,
            "class_schema": schema.model_dump(mode="json"),
            "grid": project.grid,
            "features": project.features,
            "maps": project.maps,
            "mask_format": "PNG, uint8 class ids, 255 = unlabelled; verified: 1 = verified",
        }
        zf.writestr("project.json", json.dumps(meta, indent=2))
        zf.writestr("scans.json", json.dumps(entries, indent=2))
    return target
