"""A bounded look at a scan file: its format, how many scans it holds, what their headers declare.

``probe_scans`` reads headers only (PLY and LAS/LAZ headers, the E57 XML section, NPZ array
headers, the first line of text files) and, for PTX, streams the file in 1 MiB chunks to find each
scan's header; its memory does not grow with the file. It finds what the headers can tell: a
damaged or unknown header, a file shorter than its header declares, a header without points.
``read_scans`` probes before it reads, so a file refused here is refused with the same words by
the full read (``spherelabel info``) — the server checks uploads this way and leaves the full read
to its ingest job.
"""

from __future__ import annotations

import struct
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

import numpy as np

from ..errors import ScanReadError

_CHUNK = 1 << 20
_PLY_HEADER_LIMIT = 1 << 20  # a header longer than 1 MiB is not a scan's
_PTX_HEADER_LINES = 10
_TEXT_HEAD = 1 << 16


@dataclass(frozen=True)
class ScanHead:
    """What a file's header says of one scan.

    Attributes:
        name: the scan's name as ``read_scans`` will give it (file stem, ``stem/scanK``).
        points: the declared point count; None where the header does not say (text files).
        has_pose: the header shows a scanner pose (E57, PTX, NPZ); False where it shows none
            or cannot say (PLY and LAS keep theirs in comments and VLRs the full read parses).
        bounds: ((3,), (3,)) lowest and highest world coordinates the header declares (LAS/LAZ),
            else None.
    """

    name: str
    points: int | None
    has_pose: bool = False
    bounds: tuple[tuple[float, ...], tuple[float, ...]] | None = None


def probe_scans(path: Path, fmt: str, *, columns: bool = False) -> list[ScanHead]:
    """The scans ``path`` declares, read as format ``fmt`` (a FORMATS name); ScanReadError when
    a header is damaged, declares no point or more data than the file holds. ``columns``: a
    column mapping will say which text column is which (else the first rows must tell)."""
    if fmt == "text":
        return _text(path, columns=columns)
    probe = _PROBES.get(fmt)
    heads = probe(path) if probe else [ScanHead(path.stem, None)]
    if len(heads) > 1:
        return [
            ScanHead(f"{path.stem}/scan{i}", h.points, h.has_pose, h.bounds)
            for i, h in enumerate(heads)
        ]
    return heads


def _truncated(path: Path, what: str, declared: int, held: int) -> ScanReadError:
    return ScanReadError(
        f"the header declares {declared:,} {what}, the file holds {max(held, 0):,}",
        path=path,
        hint="the file is truncated",
    )


# -- PLY -----------------------------------------------------------------------------------------
_PLY_SIZES = {
    **dict.fromkeys(("char", "int8", "uchar", "uint8"), 1),
    **dict.fromkeys(("short", "int16", "ushort", "uint16"), 2),
    **dict.fromkeys(("int", "int32", "uint", "uint32", "float", "float32"), 4),
    **dict.fromkeys(("double", "float64"), 8),
}
_VERTEX_NAMES = ("vertex", "point", "points")


def _ply(path: Path) -> list[ScanHead]:
    from plyfile import PlyData, PlyParseError

    with path.open("rb") as fh:
        head = fh.read(_PLY_HEADER_LIMIT)
    end = head.find(b"end_header")
    if not head.startswith(b"ply") or end < 0:
        try:  # plyfile's own words for a header it cannot read
            with path.open("rb") as fh:
                PlyData._parse_header(fh)
        except PlyParseError as exc:
            raise ScanReadError(f"not a valid PLY file: {exc}", path=path) from None
        raise ScanReadError("not a valid PLY file: no end_header in its first 1 MiB", path=path)
    body_start = head.find(b"\n", end) + 1
    lines = head[:end].decode("ascii", "replace").splitlines()
    fmt = ""
    elements: list[tuple[str, int, int | None]] = []  # name, count, bytes per row (None: lists)
    names: dict[str, list[str]] = {}
    for line in lines[1:]:
        parts = line.split()
        if not parts:
            continue
        if parts[0] == "format" and len(parts) >= 2:
            fmt = parts[1]
        elif parts[0] == "element" and len(parts) == 3 and parts[2].isdigit():
            elements.append((parts[1], int(parts[2]), 0))
            names[parts[1]] = []
        elif parts[0] == "property" and elements:
            name, count, size = elements[-1]
            if parts[1] == "list" or parts[1] not in _PLY_SIZES or size is None:
                elements[-1] = (name, count, None)
            else:
                elements[-1] = (name, count, size + _PLY_SIZES[parts[1]])
            names[name].append(parts[-1].lower())
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        with path.open("rb") as fh:
            try:
                PlyData._parse_header(fh)
            except PlyParseError as exc:
                raise ScanReadError(f"not a valid PLY file: {exc}", path=path) from None
    vertex = next((e for e in elements if e[0] in _VERTEX_NAMES), None)
    if vertex is None:
        raise ScanReadError("the PLY file has no vertex element", path=path)
    if not all(axis in names[vertex[0]] for axis in "xyz"):
        raise ScanReadError(
            f"the vertex element has no x/y/z (properties: {names[vertex[0]]})", path=path
        )
    if fmt.startswith("binary"):
        size = path.stat().st_size - body_start
        before = 0
        for name, count, row in elements:
            if row is None:  # list properties: the rows' sizes are not in the header
                break
            if name == vertex[0] and before + count * row > size:
                raise _truncated(path, "vertices", count, (size - before) // max(row, 1))
            before += count * row
    return [ScanHead(path.stem, vertex[1])]


# -- LAS / LAZ -----------------------------------------------------------------------------------
def _las(path: Path) -> list[ScanHead]:
    import laspy

    from .las import check_signature

    check_signature(path)
    try:
        with laspy.open(path) as reader:
            header = reader.header
            count = int(header.point_count)
            start = int(header.offset_to_point_data)
            record = int(header.point_format.size)
            compressed = bool(header.are_points_compressed)
            bounds = (
                tuple(float(v) for v in header.mins),
                tuple(float(v) for v in header.maxs),
            )
    except Exception as exc:  # laspy and lazrs raise their own types on damaged headers
        raise ScanReadError(f"damaged or truncated LAS/LAZ file: {exc}", path=path) from None
    if count == 0:
        raise ScanReadError("the LAS file holds no point", path=path)
    size = path.stat().st_size
    if not compressed and start + count * record > size:
        raise _truncated(path, "points", count, (size - start) // record)
    if compressed:
        with path.open("rb") as fh:
            fh.seek(start)
            raw = fh.read(8)
        table = struct.unpack("<q", raw)[0] if len(raw) == 8 else 0
        if len(raw) < 8 or table + 8 > size:  # the chunk table is written last
            raise ScanReadError(
                f"the LAZ file ends before its chunk table ({count:,} points declared)",
                path=path,
                hint="the file is truncated",
            )
    return [ScanHead(path.stem, count, bounds=bounds)]


# -- E57 -----------------------------------------------------------------------------------------
def _e57(path: Path) -> list[ScanHead]:
    import pye57

    with path.open("rb") as fh:
        magic = fh.read(8)
    if magic != b"ASTM-E57":
        raise ScanReadError(
            f"wrong header: an E57 file starts with {b'ASTM-E57'!r}, this one with {magic!r}",
            path=path,
        )
    try:
        e57 = pye57.E57(str(path))
        heads = []
        for i in range(e57.scan_count):
            header = e57.get_header(i)
            heads.append(ScanHead(path.stem, int(header.point_count), bool(header.has_pose())))
    except Exception as exc:  # libE57 raises its own exception types on damaged files
        raise ScanReadError(f"damaged or truncated E57 file: {exc}", path=path) from None
    if not heads:
        raise ScanReadError("the E57 file holds no scan", path=path)
    return heads


# -- PTX -----------------------------------------------------------------------------------------
class _LineReader:
    """Lines of a binary file read in chunks; ``skip`` counts newlines without splitting."""

    def __init__(self, fh: BinaryIO) -> None:
        self._fh = fh
        self._buf = b""
        self._pos = 0
        self._eof = False
        self.line = 0  # lines consumed so far

    def _fill(self) -> bool:
        if self._eof:
            return False
        chunk = self._fh.read(_CHUNK)
        self._buf = self._buf[self._pos :] + chunk
        self._pos = 0
        self._eof = not chunk
        return bool(chunk)

    def next_line(self) -> bytes | None:
        while (nl := self._buf.find(b"\n", self._pos)) < 0:
            if not self._fill():
                if self._pos >= len(self._buf):
                    return None
                nl = len(self._buf)  # a last line without a newline
                break
        text = self._buf[self._pos : nl]
        self._pos, self.line = nl + 1, self.line + 1
        return text

    def skip(self, n: int) -> int:
        """Skip up to ``n`` lines; how many there were."""
        done = 0
        while done < n:
            held = self._buf.count(b"\n", self._pos)
            if held >= n - done:
                for _ in range(n - done):
                    self._pos = self._buf.index(b"\n", self._pos) + 1
                self.line += n - done
                return n
            done += held
            self.line += held
            self._pos = len(self._buf)
            if not self._fill():
                if self._buf.strip():  # a last line without a newline
                    self._buf, self._pos, done, self.line = b"", 0, done + 1, self.line + 1
                return done
        return done


def _ptx(path: Path) -> list[ScanHead]:
    """Walk the scans' headers: ten lines, then columns × rows point lines that are skipped."""
    heads: list[ScanHead] = []
    with path.open("rb") as fh:
        lines = _LineReader(fh)
        while (text := lines.next_line()) is not None:
            if not text.strip():
                continue
            first = lines.line
            header = [text.strip()]
            while len(header) < _PTX_HEADER_LINES and (text := lines.next_line()) is not None:
                header.append(text.strip())
            if len(header) < _PTX_HEADER_LINES:
                raise ScanReadError(f"line {first}: truncated PTX scan header", path=path)
            count = _ptx_count(header, first, path)
            held = lines.skip(count)
            if held < count:
                raise ScanReadError(
                    f"scan {len(heads)} declares {count:,} points, the file ends after {held:,}",
                    path=path,
                    hint="the file is truncated",
                )
            heads.append(ScanHead(path.stem, count, has_pose=True))
    if not heads:
        raise ScanReadError("the PTX file holds no scan", path=path)
    return heads


def _ptx_count(lines: list[bytes], first_line: int, path: Path) -> int:
    from .ptx import _header

    cols, rows, _ = _header(lines, first_line, path)
    return cols * rows


# -- NPZ, KITTI, text ----------------------------------------------------------------------------
def _npz(path: Path) -> list[ScanHead]:
    try:
        with zipfile.ZipFile(path) as archive:
            keys = sorted(n.removesuffix(".npy") for n in archive.namelist())
            if "xyz" not in keys:
                raise ScanReadError(
                    f"the NPZ file has no 'xyz' array (keys: {keys})",
                    path=path,
                    hint="store points as xyz (N, 3)",
                )
            with archive.open("xyz.npy") as fh:
                major, _ = np.lib.format.read_magic(fh)
                read_header = (
                    np.lib.format.read_array_header_1_0
                    if major == 1
                    else np.lib.format.read_array_header_2_0
                )
                shape, _, dtype = read_header(fh)
    except ScanReadError:
        raise
    except (zipfile.BadZipFile, ValueError, OSError, EOFError) as exc:
        raise ScanReadError(
            f"the NPZ file holds object arrays or is damaged: {exc}", path=path
        ) from None
    if dtype.hasobject:
        raise ScanReadError(
            "the NPZ file holds object arrays or is damaged: 'xyz' is an object array", path=path
        )
    if len(shape) != 2 or shape[1] != 3 or dtype.kind != "f":
        raise ScanReadError(f"'xyz' must be (N, 3) float, got {shape} {dtype}", path=path)
    return [ScanHead(path.stem, int(shape[0]), has_pose="pose" in keys)]


def _kitti(path: Path) -> list[ScanHead]:
    from .kitti import point_count

    return [ScanHead(path.stem, point_count(path))]


def _semantic3d(path: Path) -> list[ScanHead]:
    from .semantic3d import check_first_row

    with path.open("rb") as fh:
        check_first_row(fh.readline(1 << 16), path)
    return [ScanHead(path.stem, None)]


def _head_lines(path: Path) -> bytes:
    """The file's first complete lines (up to 64 KiB)."""
    with path.open("rb") as fh:
        head = fh.read(_TEXT_HEAD)
        more = bool(fh.read(1))
    if more and b"\n" in head:
        head = head[: head.rindex(b"\n") + 1]
    return head


def _text(path: Path, *, columns: bool) -> list[ScanHead]:
    """The first rows read as the full read reads them: a bad value or layout there is found."""
    from .text import _layout, read_table

    table, names = read_table(_head_lines(path), path)
    if not columns:
        _layout(names, table.shape[1], path)
    return [ScanHead(path.stem, None)]


_PROBES = {
    "ply": _ply,
    "las": _las,
    "e57": _e57,
    "ptx": _ptx,
    "npz": _npz,
    "kitti": _kitti,
    "semantic3d": _semantic3d,
}
