"""Format detection and the public read/write entry points.

A format is found from the suffix, else from the file's first bytes (``ply``, ``LASF``,
``ASTM-E57``). Every failure reaches the caller as a typed SphereLabelError naming the file;
errors of the third-party libraries are wrapped into ScanReadError. Format modules are imported
when first used, so importing ``spherelabel.io`` stays cheap.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import FileTooLargeError, ScanReadError, SphereLabelError, UnknownFormatError
from ..scan import Scan
from ..schemas import ClassSchema, load_label_map, load_schema
from .atomic import atomic_output
from .options import ReadOptions, WriteOptions
from .probe import ScanHead, probe_scans
from .raw import finish


@dataclass(frozen=True)
class Format:
    name: str
    suffixes: tuple[str, ...]
    module: str
    writable: bool = False


FORMATS: dict[str, Format] = {
    f.name: f
    for f in (
        Format("ply", (".ply",), "ply", writable=True),
        Format("las", (".las", ".laz"), "las", writable=True),
        Format("e57", (".e57",), "e57"),
        Format("ptx", (".ptx",), "ptx"),
        Format("semantic3d", (), "semantic3d"),
        Format("kitti", (".bin",), "kitti"),
        Format("text", (".xyz", ".csv", ".txt", ".pts", ".asc"), "text"),
        Format("npz", (".npz",), "npz", writable=True),
    )
}
ALIASES = {"laz": "las", "xyz": "text", "csv": "text", "txt": "text", "semantickitti": "kitti"}
_MAGIC = {b"ply": "ply", b"LASF": "las", b"ASTM-E57": "e57", b"PK\x03\x04": "npz"}


def _known() -> str:
    return ", ".join(FORMATS)


def format_named(name: str) -> Format:
    key = ALIASES.get(name.lower(), name.lower())
    if key not in FORMATS:
        raise UnknownFormatError(f"unknown format {name!r}", hint=f"use one of {_known()}")
    return FORMATS[key]


def detect_format(path: str | Path) -> str:
    """The format name of ``path`` from its suffix, else its first bytes.

    A ``.txt`` with a ``.labels`` next to it, or with 7 values on its first line, is Semantic3D.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".txt" and _looks_semantic3d(path):
        return "semantic3d"
    for fmt in FORMATS.values():
        if suffix in fmt.suffixes:
            return fmt.name
    if path.is_file():
        with path.open("rb") as fh:
            head = fh.read(8)
        for magic, name in _MAGIC.items():
            if head.startswith(magic):
                return name
    raise UnknownFormatError(
        f"cannot tell the format of a {suffix or 'suffix-less'} file",
        path=path,
        hint=f"pass fmt= / --format, one of {_known()}",
    )


def _looks_semantic3d(path: Path) -> bool:
    if path.with_suffix(".labels").is_file():
        return True
    if not path.is_file():
        return False
    with path.open("rb") as fh:
        first = fh.readline(4096).split()
    return len(first) == 7


def _schema(schema: str | Path | ClassSchema | None) -> ClassSchema | None:
    if schema is None or isinstance(schema, ClassSchema):
        return schema
    return load_schema(schema)


def _check_file(path: Path, max_bytes: int | None) -> None:
    if not path.exists():
        raise ScanReadError("no such file", path=path)
    if not path.is_file():
        raise ScanReadError("not a file", path=path)
    size = path.stat().st_size
    if size == 0:
        raise ScanReadError("the file is empty", path=path, hint="the export or the upload failed")
    if max_bytes is not None and size > max_bytes:
        raise FileTooLargeError(
            f"the file has {size:,} bytes, over the limit of {max_bytes:,}",
            path=path,
            hint="split the scan or raise the size limit",
        )


def read_scans(
    path: str | Path,
    *,
    fmt: str | None = None,
    schema: str | Path | ClassSchema | None = None,
    max_bytes: int | None = None,
    columns: dict[str, int | str] | None = None,
    pose: np.ndarray | None = None,
    label_map: dict[int, int] | str | Path | None = None,
    labels: str | None = None,
) -> list[Scan]:
    """Every scan in ``path`` (multi-scan formats: E57, PTX), in file order.

    Args:
        fmt: a format name (see FORMATS); None detects it.
        schema: class schema the labels refer to (name, file or loaded); dataset formats
            (semantic3d, kitti) map their own ids through it; None: their default schema.
        max_bytes: refuse larger files (FileTooLargeError).
        columns: role -> column (index or header name); implies delimited text.
        pose: (4, 4) scanner-to-world overriding the file's pose (single-scan files only).
        label_map: the file's own label id -> schema id (a dict, or a TOML/CSV file for
            ``schemas.load_label_map``); wins over the schema's ``source_map``.
        labels: the property holding the labels (``classification``, ``label``, a field
            name; ``"none"``: read no labels); None: the format's usual names.
    """
    path = Path(path)
    _check_file(path, max_bytes)
    spec = format_named(fmt) if fmt else format_named(detect_format(path))
    if columns and spec.name != "text":
        if fmt:
            raise ScanReadError(f"columns= applies to delimited text, not {spec.name}", path=path)
        spec = FORMATS["text"]  # a column mapping says how to read any .txt
    # the header's faults in the words of the server's check (which reads headers only)
    probe_scans(path, spec.name, columns=bool(columns))
    resolved = _schema(schema)
    if label_map is not None and not isinstance(label_map, dict):
        label_map = load_label_map(label_map, resolved)
    opts = ReadOptions(schema=resolved, columns=columns, label_map=label_map, labels=labels)
    module = importlib.import_module(f"{__package__}.{spec.module}")
    try:
        raws = module.read(path, opts)
    except SphereLabelError:
        raise
    except MemoryError:
        raise ScanReadError("not enough memory to read the file", path=path) from None
    except Exception as exc:  # a library's own error on a damaged file: one line for the user
        raise ScanReadError(
            f"cannot read as {spec.name}: {type(exc).__name__}: {exc}",
            path=path,
            hint="the file is damaged or not in this format",
        ) from exc
    if pose is not None and len(raws) != 1:
        raise ScanReadError(
            f"pose= given but the file holds {len(raws)} scans",
            path=path,
            hint="set each scan's pose with Scan.with_pose",
        )
    return [finish(raw, path=path, pose=pose) for raw in raws]


def probe(
    path: str | Path, *, fmt: str | None = None, max_bytes: int | None = None
) -> tuple[str, list[ScanHead]]:
    """The format of ``path`` and what its headers declare, in bounded memory (``probe_scans``).

    Refuses what ``read_scans`` would refuse from the headers alone, with the same error."""
    path = Path(path)
    _check_file(path, max_bytes)
    spec = format_named(fmt) if fmt else format_named(detect_format(path))
    return spec.name, probe_scans(path, spec.name)


def read_scan(
    path: str | Path,
    *,
    fmt: str | None = None,
    schema: str | Path | ClassSchema | None = None,
    max_bytes: int | None = None,
    columns: dict[str, int | str] | None = None,
    pose: np.ndarray | None = None,
    label_map: dict[int, int] | str | Path | None = None,
    labels: str | None = None,
) -> Scan:
    """The one scan in ``path``; a multi-scan file raises ScanReadError (use read_scans)."""
    scans = read_scans(
        path, fmt=fmt, schema=schema, max_bytes=max_bytes, columns=columns, pose=pose,
        label_map=label_map, labels=labels,
    )  # fmt: skip
    if len(scans) != 1:
        raise ScanReadError(
            f"the file holds {len(scans)} scans, one was expected", path=path, hint="use read_scans"
        )
    return scans[0]


def write_scan(
    scan: Scan,
    path: str | Path,
    *,
    fmt: str | None = None,
    schema: str | Path | ClassSchema | None = None,
) -> Path:
    """Write ``scan`` to ``path`` atomically (PLY, LAS/LAZ, NPZ) and return the path.

    ``schema`` (else the scan's) checks the label ids and gives PLY class colours.
    """
    path = Path(path)
    spec = format_named(fmt) if fmt else format_named(detect_format(path))
    if not spec.writable:
        writable = ", ".join(f.name for f in FORMATS.values() if f.writable)
        raise UnknownFormatError(
            f"cannot write {spec.name} files", path=path, hint=f"write {writable}"
        )
    resolved = _schema(schema)
    if resolved is not None and scan.labels is not None:
        resolved.check_labels(scan.labels, path=path)
    opts = WriteOptions(schema=resolved, compress=path.suffix.lower() == ".laz")
    module = importlib.import_module(f"{__package__}.{spec.module}")
    try:
        with atomic_output(path) as fh:
            module.write(scan, fh, opts)
    except SphereLabelError:
        raise
    except OSError as exc:
        raise SphereLabelError(f"cannot write: {exc.strerror or exc}", path=path) from exc
    except Exception as exc:  # a library refusing the data (e.g. a field type): one line
        raise SphereLabelError(f"cannot write as {spec.name}: {exc}", path=path) from exc
    return path
