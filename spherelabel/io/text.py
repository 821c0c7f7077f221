"""Delimited text point files (XYZ, CSV, TXT, PTS) with a column mapping.

``columns`` maps a role to a column (0-based index, or a header name): ``x``, ``y``, ``z``
(required), ``intensity``, ``r``/``g``/``b`` (or ``red``/``green``/``blue``), ``label``; any other
key becomes a field of that name. Without ``columns`` the header row (first line, when it is
not numeric; CloudCompare's ``//X,Y,Z`` too) names the columns, else the column count decides:
3 = x y z, 4 = x y z intensity, 6 = x y z r g b, 7 = x y z intensity r g b.

Parsing is one ``np.fromstring`` call over the whole body (C speed, ~1 s per 7 M values here);
only a failed parse walks the lines in Python, to say which line is wrong.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import ScanReadError
from .options import LABELS_NONE, ReadOptions
from .raw import INTENSITY_NAMES, LABEL_NAMES, RawScan, file_labels, to_rgb8

DEFAULT_LAYOUTS: dict[int, dict[str, int]] = {
    3: {"x": 0, "y": 1, "z": 2},
    4: {"x": 0, "y": 1, "z": 2, "intensity": 3},
    6: {"x": 0, "y": 1, "z": 2, "r": 3, "g": 4, "b": 5},
    7: {"x": 0, "y": 1, "z": 2, "intensity": 3, "r": 4, "g": 5, "b": 6},
}
_ROLE_ALIASES = {
    **{name: "intensity" for name in INTENSITY_NAMES},
    **{name: "label" for name in LABEL_NAMES},
    "red": "r",
    "green": "g",
    "blue": "b",
}


def _is_number(token: bytes) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True


def _split(line: bytes, delimiter: bytes | None) -> list[bytes]:
    if not delimiter or not line.strip():
        return line.split()
    return [t.strip() for t in line.split(delimiter)]


def parse_numbers(body: bytes, ncols: int, *, path: Path, first_line: int = 1) -> np.ndarray:
    """(M, ncols) float64 from whitespace-separated numbers (rows on lines).

    Raises ScanReadError naming the first bad line when a value is not a number or the value
    count is not a multiple of ``ncols``.
    """
    try:
        values = np.fromstring(body, sep=" ")
    except ValueError:
        values = None
    if values is not None and values.size % ncols == 0:
        return values.reshape(-1, ncols)
    for number, line in enumerate(body.splitlines(), start=first_line):
        tokens = line.split()
        if tokens and (len(tokens) != ncols or not all(_is_number(t) for t in tokens)):
            shown = line[:60].decode("utf-8", "replace")
            raise ScanReadError(
                f"line {number}: expected {ncols} numbers, got {shown!r}",
                path=path,
                hint="every data row needs the same number of numeric columns",
            )
    raise ScanReadError(f"cannot parse the numbers (not a multiple of {ncols})", path=path)


def _delimiter(line: bytes) -> bytes | None:
    for candidate in (b",", b";", b"\t"):
        if candidate in line:
            return candidate
    return None


def _resolve(
    columns: dict[str, int | str], names: list[str] | None, ncols: int, path: Path
) -> dict[str, int]:
    """Role -> column index, validated against the header and the column count."""
    out: dict[str, int] = {}
    lowered = [n.lower() for n in names] if names else []
    for role, where in columns.items():
        if isinstance(where, str):
            if where.lower() not in lowered:
                raise ScanReadError(
                    f"columns: {role!r} refers to {where!r}, not in the header {names}", path=path
                )
            index = lowered.index(where.lower())
        else:
            index = int(where)
        if not 0 <= index < ncols:
            raise ScanReadError(
                f"columns: {role!r} = {index} but the file has {ncols} columns (0..{ncols - 1})",
                path=path,
            )
        out[_ROLE_ALIASES.get(role.lower(), role.lower())] = index
    missing = [r for r in ("x", "y", "z") if r not in out]
    if missing:
        raise ScanReadError(
            f"columns: no column for {', '.join(missing)}",
            path=path,
            hint='pass e.g. columns={"x": 0, "y": 1, "z": 2, "intensity": 3}',
        )
    return out


def _layout(names: list[str] | None, ncols: int, path: Path) -> dict[str, int]:
    if names:
        return _resolve({n: i for i, n in enumerate(names)}, names, ncols, path)
    if ncols not in DEFAULT_LAYOUTS:
        raise ScanReadError(
            f"{ncols} columns without a header: cannot tell which is which",
            path=path,
            hint='pass a column mapping, e.g. columns={"x": 0, "y": 1, "z": 2, "intensity": 3}',
        )
    return DEFAULT_LAYOUTS[ncols]


def read_table(data: bytes, path: Path) -> tuple[np.ndarray, list[str] | None]:
    """(M, C) float64 values and the header names (None without a header row)."""
    data = data.removeprefix(b"\xef\xbb\xbf")
    lines = data.split(b"\n", 2)
    first = lines[0].strip()
    delimiter = _delimiter(first)
    tokens = _split(first, delimiter)
    names: list[str] | None = None
    body_start, first_line = 0, 1
    if not tokens or not all(_is_number(t) for t in tokens):
        head = first.lstrip(b"/#").strip()
        names = [t.decode("utf-8", "replace") for t in _split(head, delimiter)]
        body_start, first_line = len(lines[0]) + 1, 2
        second = lines[1].strip() if len(lines) > 1 else b""
        tokens = _split(second, delimiter)
        if not tokens:
            raise ScanReadError("a header row but no data rows", path=path)
    ncols = len(tokens)
    body = data[body_start:]
    if delimiter in (b",", b";"):
        body = body.replace(delimiter, b" ")
    if names is not None and len(names) != ncols:
        raise ScanReadError(
            f"the header names {len(names)} columns, the rows have {ncols}", path=path
        )
    return parse_numbers(body, ncols, path=path, first_line=first_line), names


def read(path: Path, opts: ReadOptions) -> list[RawScan]:
    table, names = read_table(path.read_bytes(), path)
    roles = (
        _resolve(opts.columns, names, table.shape[1], path)
        if opts.columns
        else _layout(names, table.shape[1], path)
    )
    raw = RawScan(xyz=table[:, [roles["x"], roles["y"], roles["z"]]])
    if "intensity" in roles:
        raw.intensity = table[:, roles["intensity"]].astype(np.float32)
    if all(c in roles for c in "rgb"):
        raw.rgb = to_rgb8(table[:, roles["r"]], table[:, roles["g"]], table[:, roles["b"]])
    if "label" in roles and (opts.labels or "").lower() != LABELS_NONE:
        raw.labels, raw.schema = file_labels(table[:, roles["label"]], opts, path=path)
    taken = {"x", "y", "z", "intensity", "r", "g", "b", "label"}
    raw.fields = {role: table[:, i].copy() for role, i in roles.items() if role not in taken}
    return [raw]
