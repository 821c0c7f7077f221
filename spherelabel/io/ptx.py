"""Leica PTX: one or more scans per file, each with its own header and scanner pose.

A scan is ten header lines — columns, rows, the registered scanner position (3 values), its
axes (3 lines of 3), and a 4×4 transform whose rows are written row-vector style
(``p_world = [x y z 1] @ M``, translation in the last row) — followed by ``rows × columns``
point lines ``x y z intensity [r g b]`` in the scanner's frame. ``0 0 0`` points are missing
returns (dropped and noted by the common rules). Points are stored column after column, so
``row_index``/``column_index`` fields are given. Bodies are parsed with one ``np.fromstring``
per scan.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import ScanReadError
from .options import ReadOptions
from .raw import RawScan, to_rgb8
from .text import parse_numbers

HEADER_LINES = 10


def _header(lines: list[bytes], first_line: int, path: Path) -> tuple[int, int, np.ndarray]:
    """(columns, rows, pose 4×4 scanner-to-world) from a scan's ten header lines."""
    try:
        cols, rows = int(lines[0]), int(lines[1])
        matrix = np.array(b" ".join(lines[6:10]).split(), dtype=np.float64)
        axes = np.array(b" ".join(lines[2:6]).split(), dtype=np.float64)
    except ValueError:
        raise ScanReadError(
            f"line {first_line}: wrong PTX scan header (expected columns, rows, position, "
            "axes and a 4×4 matrix)",
            path=path,
        ) from None
    if cols < 0 or rows < 0 or matrix.size != 16 or axes.size != 12:
        raise ScanReadError(f"line {first_line}: wrong PTX scan header", path=path)
    m = matrix.reshape(4, 4)
    pose = np.eye(4)
    pose[:3, :3] = m[:3, :3].T
    pose[:3, 3] = m[3, :3]
    return cols, rows, pose


def read(path: Path, opts: ReadOptions) -> list[RawScan]:
    data = path.read_bytes()
    ends = np.flatnonzero(np.frombuffer(data, dtype=np.uint8) == ord("\n"))
    if not data.endswith(b"\n"):
        ends = np.append(ends, len(data))
    starts = np.concatenate([[0], ends[:-1] + 1])
    n_lines = len(ends)
    scans: list[RawScan] = []
    line = 0
    while line < n_lines:
        if not data[starts[line] : ends[line]].strip():
            line += 1
            continue
        if line + HEADER_LINES > n_lines:
            raise ScanReadError(f"line {line + 1}: truncated PTX scan header", path=path)
        head = [data[starts[i] : ends[i]].strip() for i in range(line, line + HEADER_LINES)]
        cols, rows, pose = _header(head, line + 1, path)
        count = cols * rows
        body_first = line + HEADER_LINES
        if body_first + count > n_lines:
            raise ScanReadError(
                f"scan {len(scans)} declares {count:,} points, the file ends after "
                f"{n_lines - body_first:,}",
                path=path,
                hint="the file is truncated",
            )
        body = data[starts[body_first] : ends[body_first + count - 1]] if count else b""
        width = len(data[starts[body_first] : ends[body_first]].split()) if count else 4
        if width not in (4, 7):
            raise ScanReadError(
                f"line {body_first + 1}: a PTX point has 4 or 7 values, this one {width}", path=path
            )
        table = parse_numbers(body, width, path=path, first_line=body_first + 1)
        if len(table) != count:
            raise ScanReadError(
                f"scan {len(scans)}: {len(table):,} points for {count:,} declared", path=path
            )
        local = table[:, :3]
        raw = RawScan(
            xyz=local @ pose[:3, :3].T + pose[:3, 3],
            pose=pose,
            intensity=table[:, 3].astype(np.float32),
            name=f"{path.stem}/scan{len(scans)}",
        )
        if width == 7:
            raw.rgb = to_rgb8(table[:, 4], table[:, 5], table[:, 6])
        index = np.arange(count, dtype=np.int64)
        raw.fields = {
            "row_index": (index % max(rows, 1)).astype(np.int32),
            "column_index": (index // max(rows, 1)).astype(np.int32),
        }
        scans.append(raw)
        line = body_first + count
    if not scans:
        raise ScanReadError("the PTX file holds no scan", path=path)
    if len(scans) == 1:
        scans[0].name = path.stem
    return scans
