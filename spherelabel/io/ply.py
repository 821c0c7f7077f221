"""PLY (ascii and binary) through plyfile, with a numpy fast path for ascii vertices.

Reading: the ``vertex`` element's x/y/z, intensity and label under their common names
(case-insensitive, see ``raw.INTENSITY_NAMES``/``LABEL_NAMES``), red/green/blue colours; every
other scalar property becomes a field.

Writing (binary little-endian): x/y/z, intensity (float32), red/green/blue, label (uchar class
id) and the fields. Georeferenced coordinates are written as *double* world coordinates whenever
float32 would lose more than ~0.1 mm (|coordinate| > 1 km), so any PLY reader gets them right;
otherwise float32. The pose, schema name and CRS go into ``comment spherelabel <key> <value>``
header lines and are restored on read. A labelled scan without colours gets its schema's class
colours (flagged by a comment, so reading it back does not invent scan colours).
"""

from __future__ import annotations

from pathlib import Path
from typing import BinaryIO

import numpy as np
from plyfile import PlyData, PlyElement, PlyParseError

from ..errors import ScanReadError
from ..scan import Scan
from ..schemas import load_schema
from .options import ReadOptions, WriteOptions
from .raw import INTENSITY_NAMES, RGB_NAMES, RawScan, file_labels, label_field, to_rgb8
from .text import parse_numbers

FLOAT32_SAFE_M = 1000.0
"""Largest |world coordinate| still written as float32 (spacing there ~6e-5 m)."""

_TAG = "spherelabel "
_PALETTE_TAG = "rgb class_palette"
_PLY_TYPES = {"i1", "u1", "i2", "u2", "i4", "u4", "f4", "f8"}
_VERTEX_NAMES = ("vertex", "point", "points")
_ASCII_TYPES = {
    **dict.fromkeys(("char", "int8"), "i1"),
    **dict.fromkeys(("uchar", "uint8"), "u1"),
    **dict.fromkeys(("short", "int16"), "i2"),
    **dict.fromkeys(("ushort", "uint16"), "u2"),
    **dict.fromkeys(("int", "int32"), "i4"),
    **dict.fromkeys(("uint", "uint32"), "u4"),
    **dict.fromkeys(("float", "float32"), "f4"),
    **dict.fromkeys(("double", "float64"), "f8"),
}


def _metadata(comments: list[str]) -> dict[str, str]:
    meta = {}
    for line in comments:
        if line.startswith(_TAG):
            key, _, value = line[len(_TAG) :].partition(" ")
            meta[key] = value.strip()
    return meta


def _find(names: dict[str, str], candidates: tuple[str, ...]) -> str | None:
    return next((names[c] for c in candidates if c in names), None)


def _ascii_vertices(data: bytes, path: Path) -> tuple[dict[str, np.ndarray], list[str]] | None:
    """Columns of an ascii PLY whose first element is the vertices without list properties,
    parsed with one ``np.fromstring`` (plyfile's ascii reader is ~10× slower); else None."""
    end = data.find(b"end_header")
    if end < 0:
        return None
    body_start = data.find(b"\n", end) + 1
    header = data[:end].decode("ascii", "replace").splitlines()
    elements: list[tuple[str, int, list[tuple[str, str] | None]]] = []
    comments = []
    for line in header[1:]:
        parts = line.split()
        if parts and parts[0] == "comment":
            comments.append(line.strip()[len("comment ") :])
        elif parts and parts[0] == "element" and len(parts) == 3 and parts[2].isdigit():
            elements.append((parts[1], int(parts[2]), []))
        elif parts and parts[0] == "property" and elements:
            is_list = parts[1] == "list" or len(parts) != 3 or parts[1] not in _ASCII_TYPES
            elements[-1][2].append(None if is_list else (parts[2], parts[1]))
    if not elements or elements[0][0] not in _VERTEX_NAMES or None in elements[0][2]:
        return None
    _, count, props = elements[0]
    columns = [p for p in props if p is not None]
    if not columns:
        return None
    ends = body_start + np.flatnonzero(
        np.frombuffer(data, dtype=np.uint8, offset=body_start) == ord("\n")
    )
    if not data.endswith(b"\n"):
        ends = np.append(ends, len(data))
    if len(ends) < count:
        raise ScanReadError(
            f"the header declares {count:,} vertices, the file ends after {len(ends):,} lines",
            path=path,
            hint="the file is truncated",
        )
    body = data[body_start : ends[count - 1]] if count else b""
    table = parse_numbers(body, len(columns), path=path, first_line=len(header) + 2)
    if len(table) != count:
        raise ScanReadError(f"{len(table):,} vertices for {count:,} declared", path=path)
    out = {
        name: table[:, i]
        if name.lower() in ("x", "y", "z")
        else table[:, i].astype(_ASCII_TYPES[kind])
        for i, (name, kind) in enumerate(columns)
    }
    return out, comments


def _vertices(path: Path) -> tuple[dict[str, np.ndarray], list[str]]:
    """The vertex element's scalar properties (name -> (N,) array) and the header comments."""
    with path.open("rb") as fh:
        head = fh.read(4096)
    if head.startswith(b"ply") and b"format ascii" in head:
        fast = _ascii_vertices(path.read_bytes(), path)
        if fast is not None:
            return fast
    try:
        ply = PlyData.read(str(path))
    except PlyParseError as exc:
        raise ScanReadError(f"not a valid PLY file: {exc}", path=path) from None
    vertex = next((el for el in ply.elements if el.name in _VERTEX_NAMES), None)
    if vertex is None:
        raise ScanReadError("the PLY file has no vertex element", path=path)
    data = vertex.data
    scalar = [n for n in data.dtype.names or () if data.dtype[n].kind in "iufb"]
    return {n: data[n] for n in scalar}, list(ply.comments)


def read(path: Path, opts: ReadOptions) -> list[RawScan]:
    data, comments = _vertices(path)
    names = {n.lower(): n for n in data}
    if not all(axis in names for axis in "xyz"):
        raise ScanReadError(
            f"the vertex element has no x/y/z (properties: {list(names)})", path=path
        )
    n = len(data[names["x"]])
    meta = _metadata(comments)
    xyz = np.empty((n, 3), dtype=np.float64)
    for i, axis in enumerate("xyz"):
        xyz[:, i] = data[names[axis]]
    raw = RawScan(xyz=xyz, crs=meta.get("crs"))
    if "pose" in meta:
        raw.pose = np.array(meta["pose"].split(), dtype=np.float64).reshape(4, 4)
    used = {names[a] for a in "xyz"}
    if (key := _find(names, INTENSITY_NAMES)) is not None:
        raw.intensity = np.array(data[key], dtype=np.float32)  # a copy, not a view of the mmap
        used.add(key)
    for triple in RGB_NAMES:
        if all(c in names for c in triple):
            cols = [names[c] for c in triple]
            used.update(cols)
            if meta.get("rgb") != "class_palette":
                raw.rgb = to_rgb8(*(data[c] for c in cols))
            break
    if (key := label_field(list(data), opts, path)) is not None:
        own = "written by SphereLabel" in comments
        raw.labels, raw.schema = file_labels(
            data[key], opts, own=own, stored_schema=meta.get("schema"), path=path
        )
        used.add(key)
    raw.fields = {name: np.array(values) for name, values in data.items() if name not in used}
    return [raw]


def _ply_dtype(arr: np.ndarray) -> np.dtype:
    """The PLY scalar type that holds ``arr`` without loss."""
    if arr.dtype.kind == "b":
        return np.dtype("u1")
    code = arr.dtype.str.lstrip("<>|=")
    if code in _PLY_TYPES:
        return np.dtype(code)
    if arr.dtype.kind in "iu" and arr.size:
        lo, hi = int(arr.min()), int(arr.max())
        if lo >= np.iinfo(np.int32).min and hi <= np.iinfo(np.int32).max:
            return np.dtype("i4")
    return np.dtype("f8")


def write(scan: Scan, fh: BinaryIO, opts: WriteOptions) -> None:
    n = len(scan)
    reach = float(np.abs(scan.offset).max()) + float(np.abs(scan.xyz).max(initial=0.0))
    double = reach > FLOAT32_SAFE_M
    coord = "f8" if double else "f4"
    comments = ["written by SphereLabel"]
    if not np.array_equal(scan.pose, np.eye(4)):
        comments.append(_TAG + "pose " + " ".join(repr(float(v)) for v in scan.pose.ravel()))
    if scan.crs:
        comments.append(_TAG + "crs " + scan.crs.replace("\n", " "))
    schema = opts.schema or (load_schema(scan.schema) if scan.schema else None)
    if schema is not None and scan.labels is not None:
        comments.append(_TAG + "schema " + schema.name)
    rgb = scan.rgb
    if rgb is None and scan.labels is not None and schema is not None:
        rgb = schema.palette()[scan.labels]
        comments.append(_TAG + _PALETTE_TAG)

    columns: list[tuple[str, np.ndarray]] = []
    world = (
        scan.xyz.astype(np.float64) + scan.offset
        if double
        else scan.xyz + scan.offset.astype(np.float32)
    )
    columns += [(axis, world[:, i]) for i, axis in enumerate("xyz")]
    if scan.intensity is not None:
        columns.append(("intensity", scan.intensity.astype(np.float32)))
    if rgb is not None:
        columns += [(c, rgb[:, i]) for i, c in enumerate(("red", "green", "blue"))]
    if scan.labels is not None:
        columns.append(("label", scan.labels))
    columns += list(scan.fields.items())

    dtype = [
        (name, coord if i < 3 else _ply_dtype(arr).str) for i, (name, arr) in enumerate(columns)
    ]
    table = np.empty(n, dtype=dtype)
    for name, arr in columns:
        table[name] = arr
    element = PlyElement.describe(table, "vertex")
    PlyData([element], text=False, byte_order="<", comments=comments).write(fh)
