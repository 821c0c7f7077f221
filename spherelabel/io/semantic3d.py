"""Semantic3D: ``NAME.txt`` rows ``x y z intensity r g b`` and an optional ``NAME.labels``.

The ``.labels`` file holds one integer per point (0 = unlabelled, 1..8 the benchmark classes);
they are mapped through the schema's ``source_map`` (default schema ``semantic3d``). The scanner
pose is not in the files (scanner at the origin unless given).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import LabelError, ScanReadError
from ..schemas import load_schema
from .options import ReadOptions
from .raw import RawScan, check_count, labels_from_source, to_rgb8
from .text import parse_numbers

DEFAULT_SCHEMA = "semantic3d"
COLUMNS = 7


def labels_path(path: Path) -> Path:
    return path.with_suffix(".labels")


def check_first_row(first: bytes, path: Path) -> None:
    """ScanReadError unless the file's first line ``first`` has the Semantic3D columns."""
    values = first.split()
    if len(values) != COLUMNS:
        raise ScanReadError(
            f"a Semantic3D row has {COLUMNS} values (x y z intensity r g b), "
            f"the first has {len(values)}",
            path=path,
            hint="for other layouts read it as format 'text' with columns=",
        )


def read(path: Path, opts: ReadOptions) -> list[RawScan]:
    data = path.read_bytes()
    check_first_row(data.split(b"\n", 1)[0], path)
    table = parse_numbers(data, COLUMNS, path=path)
    raw = RawScan(
        xyz=table[:, :3],
        intensity=table[:, 3].astype(np.float32),
        rgb=to_rgb8(table[:, 4], table[:, 5], table[:, 6]),
    )
    label_file = labels_path(path)
    if label_file.is_file():
        schema = opts.schema or load_schema(DEFAULT_SCHEMA)
        try:
            ids = parse_numbers(label_file.read_bytes(), 1, path=label_file)[:, 0]
        except ScanReadError as exc:
            raise LabelError(exc.problem, path=label_file, hint=exc.hint) from None
        check_count(ids, len(table), what=label_file.name, path=label_file)
        if not np.array_equal(ids, np.round(ids)):
            raise LabelError("label values are not whole numbers", path=label_file)
        raw.labels = labels_from_source(
            ids.astype(np.int64), schema, path=label_file, notes=raw.notes
        )
        raw.schema = schema.name
    return [raw]
