"""NPZ: numpy's zip of arrays, the lossless exchange format between SphereLabel steps.

Keys (all but ``xyz`` optional):
    xyz        (N, 3) float64 world coordinates, or float32 relative to ``offset``
    offset     (3,) float64 added to ``xyz`` (default 0)
    pose       (4, 4) float64 scanner-to-world
    intensity  (N,) float;  rgb (N, 3) uint8;  labels (N,) integer schema ids (255 = not labelled)
    field_NAME (N,) any numeric: the field NAME
    schema, crs, name: 0-d strings
Loaded without pickle: object arrays are refused.
"""

from __future__ import annotations

from pathlib import Path
from typing import BinaryIO

import numpy as np

from ..errors import ScanReadError
from ..scan import Scan
from ..schemas import load_schema
from .options import ReadOptions, WriteOptions
from .raw import RawScan, check_count, file_labels, label_field

FIELD_PREFIX = "field_"
_KNOWN = {"xyz", "offset", "pose", "intensity", "rgb", "labels", "schema", "crs", "name"}


def _text(arrays: dict[str, np.ndarray], key: str) -> str | None:
    return str(arrays[key]) if key in arrays else None


def read(path: Path, opts: ReadOptions) -> list[RawScan]:
    try:
        with np.load(path, allow_pickle=False) as archive:
            arrays = {k: archive[k] for k in archive.files}
    except ValueError as exc:
        raise ScanReadError(
            f"the NPZ file holds object arrays or is damaged: {exc}", path=path
        ) from None
    if "xyz" not in arrays:
        raise ScanReadError(
            f"the NPZ file has no 'xyz' array (keys: {sorted(arrays)})",
            path=path,
            hint="store points as xyz (N, 3)",
        )
    xyz = arrays["xyz"]
    if xyz.ndim != 2 or xyz.shape[1] != 3 or xyz.dtype.kind != "f":
        raise ScanReadError(f"'xyz' must be (N, 3) float, got {xyz.shape} {xyz.dtype}", path=path)
    n = len(xyz)
    for key in ("intensity", "rgb", *(k for k in arrays if k.startswith(FIELD_PREFIX))):
        if key in arrays and len(arrays[key]) != n:
            raise ScanReadError(
                f"'{key}' has {len(arrays[key]):,} rows for {n:,} points", path=path
            )
    offset = arrays.get("offset", np.zeros(3)).astype(np.float64).reshape(3)
    raw = RawScan(
        xyz=xyz.astype(np.float64) + offset,
        origin_hint=offset,
        crs=_text(arrays, "crs"),
        name=_text(arrays, "name") or "",
    )
    if "pose" in arrays:
        raw.pose = arrays["pose"].astype(np.float64).reshape(4, 4)
    if "intensity" in arrays:
        raw.intensity = arrays["intensity"].astype(np.float32).reshape(-1)
    if "rgb" in arrays:
        raw.rgb = arrays["rgb"].astype(np.uint8).reshape(-1, 3)
    per_point = ["labels"] if "labels" in arrays else []
    per_point += [k for k in arrays if k.startswith(FIELD_PREFIX)]
    label_key = (
        ("labels" if "labels" in arrays else None)
        if opts.labels is None
        else label_field([k.removeprefix(FIELD_PREFIX) for k in per_point], opts, path)
    )
    if label_key is not None:
        label_key = label_key if label_key == "labels" else FIELD_PREFIX + label_key
        check_count(arrays[label_key], n, what=f"'{label_key}'", path=path)
        name = _text(arrays, "schema")
        raw.labels, raw.schema = file_labels(
            arrays[label_key], opts, own=name is not None, stored_schema=name, path=path
        )
    for key, arr in arrays.items():
        if (
            key.startswith(FIELD_PREFIX)
            and raw.labels is not None
            and key == f"{FIELD_PREFIX}{opts.labels}"
        ):
            continue
        if key.startswith(FIELD_PREFIX):
            raw.fields[key.removeprefix(FIELD_PREFIX)] = arr
        elif key not in _KNOWN:
            raw.notes.append(f"ignored unknown NPZ key {key!r}")
    return [raw]


def write(scan: Scan, fh: BinaryIO, opts: WriteOptions) -> None:
    arrays: dict[str, np.ndarray] = {"xyz": scan.xyz, "offset": scan.offset}
    if not np.array_equal(scan.pose, np.eye(4)):
        arrays["pose"] = scan.pose
    for key in ("intensity", "rgb", "labels"):
        value = getattr(scan, key)
        if value is not None:
            arrays[key] = value
    schema = opts.schema or (load_schema(scan.schema) if scan.schema else None)
    if schema is not None and scan.labels is not None:
        arrays["schema"] = np.array(schema.name)
    if scan.crs:
        arrays["crs"] = np.array(scan.crs)
    arrays["name"] = np.array(scan.name)
    arrays.update({FIELD_PREFIX + k: v for k, v in scan.fields.items()})
    np.savez(fh, **arrays)  # type: ignore[arg-type]
