"""E57 through pye57: every scan (``data3D`` entry) of a file is one Scan, with its pose.

Points are stored in each scan's own frame; they are moved to the file's world frame with the
scan's pose (rotation quaternion + translation), which becomes ``Scan.pose``. Cartesian
coordinates are used, or spherical ones (range, azimuth, elevation) when there are none.
Points flagged invalid (``cartesianInvalidState``/``sphericalInvalidState`` non-zero) are
dropped and noted. ``rowIndex``/``columnIndex`` become the fields ``row_index``/``column_index``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pye57

from ..errors import ScanReadError
from .options import ReadOptions
from .raw import RawScan, to_rgb8

_MAGIC = b"ASTM-E57"


def _local_xyz(data: dict[str, np.ndarray], *, path: Path, index: int) -> np.ndarray:
    """(N, 3) float64 points in the scan's own frame."""
    if all(f"cartesian{a}" in data for a in "XYZ"):
        return np.column_stack([data[f"cartesian{a}"] for a in "XYZ"]).astype(np.float64)
    if all(f"spherical{k}" in data for k in ("Range", "Azimuth", "Elevation")):
        r, az, el = (
            data[f"spherical{k}"].astype(np.float64) for k in ("Range", "Azimuth", "Elevation")
        )
        flat = r * np.cos(el)
        return np.column_stack([flat * np.cos(az), flat * np.sin(az), r * np.sin(el)])
    raise ScanReadError(
        f"E57 scan {index} has neither cartesian nor spherical coordinates", path=path
    )


def _scan(e57: pye57.E57, index: int, path: Path) -> RawScan:
    header = e57.get_header(index)
    data = e57.read_scan_raw(index, ignore_unsupported_fields=True)
    invalid = np.zeros(header.point_count, dtype=bool)
    for key in ("cartesianInvalidState", "sphericalInvalidState"):
        if key in data:
            invalid |= data[key] != 0
    notes = []
    if invalid.any():
        data = {k: v[~invalid] for k, v in data.items()}
        notes.append(f"dropped {int(invalid.sum()):,} points flagged invalid in the E57 file")
    local = _local_xyz(data, path=path, index=index)
    pose = np.eye(4)
    if header.has_pose():
        pose[:3, :3] = header.rotation_matrix
        pose[:3, 3] = header.translation
    world = local @ pose[:3, :3].T + pose[:3, 3]
    raw = RawScan(xyz=world, pose=pose, name=f"{path.stem}/scan{index}", notes=notes)
    if "intensity" in data:
        raw.intensity = data["intensity"].astype(np.float32)
    if all(f"color{c}" in data for c in ("Red", "Green", "Blue")):
        raw.rgb = to_rgb8(data["colorRed"], data["colorGreen"], data["colorBlue"])
    for key, name in (("rowIndex", "row_index"), ("columnIndex", "column_index")):
        if key in data:
            raw.fields[name] = data[key].astype(np.int32)
    return raw


def read(path: Path, opts: ReadOptions) -> list[RawScan]:
    with path.open("rb") as fh:
        magic = fh.read(len(_MAGIC))
    if magic != _MAGIC:
        raise ScanReadError(
            f"wrong header: an E57 file starts with {_MAGIC!r}, this one with {magic!r}", path=path
        )
    try:
        e57 = pye57.E57(str(path))
        scans = [_scan(e57, i, path) for i in range(e57.scan_count)]
    except ScanReadError:
        raise
    except Exception as exc:  # libE57 raises its own exception types on damaged files
        raise ScanReadError(f"damaged or truncated E57 file: {exc}", path=path) from None
    if not scans:
        raise ScanReadError("the E57 file holds no scan", path=path)
    if len(scans) == 1:
        scans[0].name = path.stem
    return scans
