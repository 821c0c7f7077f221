"""SemanticKITTI: ``NAME.bin`` (float32 x, y, z, remission per point) and ``NAME.label``.

Labels are uint32: the semantic id is the low 16 bits (mapped through the schema's
``source_map``, default ``semantickitti_small``), the instance id the high 16 bits (kept as the
field ``instance``). A ``.label`` file next to the ``.bin`` is read when present (also in a
sibling ``labels/`` folder, the dataset's layout). The sensor is at the origin.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import LabelError, ScanReadError
from ..schemas import load_schema
from .options import ReadOptions
from .raw import RawScan, check_count, labels_from_source

DEFAULT_SCHEMA = "semantickitti_small"
RECORD = np.dtype([("xyz", "<f4", 3), ("remission", "<f4")])


def labels_path(path: Path) -> Path | None:
    """The .label file of a .bin: same folder, or ``../labels/`` (velodyne/labels layout)."""
    for candidate in (
        path.with_suffix(".label"),
        path.parent.parent / "labels" / f"{path.stem}.label",
    ):
        if candidate.is_file():
            return candidate
    return None


def point_count(path: Path) -> int:
    """Points in a KITTI .bin file, from its size; ScanReadError when it is not whole records."""
    size = path.stat().st_size
    if size % RECORD.itemsize:
        raise ScanReadError(
            f"size {size:,} bytes is not a multiple of {RECORD.itemsize} "
            "(float32 x, y, z, remission)",
            path=path,
            hint="the file is truncated or not a KITTI .bin scan",
        )
    return size // RECORD.itemsize


def read(path: Path, opts: ReadOptions) -> list[RawScan]:
    point_count(path)
    points = np.fromfile(path, dtype=RECORD)
    raw = RawScan(
        xyz=points["xyz"].astype(np.float64),
        pose=np.eye(4),
        intensity=points["remission"].copy(),
    )
    label_file = labels_path(path)
    if label_file is not None:
        label_size = label_file.stat().st_size
        if label_size % 4:
            raise LabelError(
                f"size {label_size:,} bytes is not a multiple of 4 (uint32)", path=label_file
            )
        values = np.fromfile(label_file, dtype="<u4")
        check_count(values, len(points), what=label_file.name, path=label_file)
        schema = opts.schema or load_schema(DEFAULT_SCHEMA)
        raw.labels = labels_from_source(
            (values & 0xFFFF).astype(np.int64), schema, path=label_file, notes=raw.notes
        )
        raw.fields["instance"] = (values >> 16).astype(np.uint16)
        raw.schema = schema.name
    return [raw]
