"""What a format reader hands back (world coordinates in float64) and how it becomes a ``Scan``.

Every reader fills a ``RawScan``; ``finish`` then applies the same rules to all formats:
rows with a NaN/Inf coordinate are dropped and counted, points at the scanner origin (no
direction) are dropped and noted, and the scanner origin is subtracted in float64 before the
coordinates become float32. The origin is the pose translation when the pose is known, else the
reader's hint (the LAS header offset), else the mean rounded to whole kilometres (0 for a scan
near the origin); a candidate more than 10 km from the points is replaced by that rounded mean.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import LabelError, ScanReadError
from ..scan import UNLABELLED, ReadReport, Scan
from ..schemas import ClassSchema, apply_label_map, load_schema, unknown_ids_error
from .options import LABELS_NONE, ReadOptions

FAR_FROM_POINTS_M = 10_000.0
"""An origin candidate this far from the points' mean cannot be their scanner (precision guard)."""

ORIGIN_ROUNDING_M = 1000.0
"""The fallback origin is the points' mean rounded to this step (metres)."""

AT_ORIGIN_M = 1e-4
"""A point closer than this to the scanner has no direction: it is dropped."""

MEAN_SAMPLE = 10_000
"""The origin fallback only needs the mean to ~1 m: it is taken over this many points at most."""

RIGID_TOLERANCE = 1e-4
"""|RᵀR - I| allowed in a pose (files print rotations with few digits)."""


@dataclass
class RawScan:
    """One scan as read from a file, before the common rules.

    Attributes:
        xyz: (N, 3) float64 world coordinates; non-finite rows allowed (dropped by ``finish``).
        pose: (4, 4) float64 scanner-to-world, or None when the file does not say.
        origin_hint: (3,) float64 origin to subtract when the pose is unknown (LAS header offset).
        intensity, rgb, labels, fields: as in ``Scan``, length N; labels already schema ids.
    """

    xyz: np.ndarray
    pose: np.ndarray | None = None
    origin_hint: np.ndarray | None = None
    intensity: np.ndarray | None = None
    rgb: np.ndarray | None = None
    labels: np.ndarray | None = None
    fields: dict[str, np.ndarray] = field(default_factory=dict)
    name: str = ""
    crs: str | None = None
    schema: str | None = None
    notes: list[str] = field(default_factory=list)


def _origin(xyz: np.ndarray, candidate: np.ndarray | None, notes: list[str]) -> np.ndarray:
    """(3,) float64 origin to subtract from (N, 3) float64 finite ``xyz``."""
    mean = xyz[:: max(1, len(xyz) // MEAN_SAMPLE)].mean(axis=0)
    if candidate is not None:
        distance = float(np.linalg.norm(mean - candidate))
        if distance <= FAR_FROM_POINTS_M:
            return np.asarray(candidate, dtype=np.float64)
        notes.append(
            f"scanner origin is {distance / 1000:.1f} km from the points; offset set to their mean"
        )
    return np.round(mean / ORIGIN_ROUNDING_M) * ORIGIN_ROUNDING_M


def _relative(xyz: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """(N, 3) float32 ``xyz - offset``, subtracted in float64 (skipped for a zero offset)."""
    if not offset.any():
        return xyz.astype(np.float32)
    out = np.empty(xyz.shape, dtype=np.float32)
    np.subtract(xyz.T, offset[:, None], out=out.T, casting="same_kind")  # faster than (N,3)-(3,)
    return out


def _near(xyz: np.ndarray, point: np.ndarray) -> np.ndarray:
    """(K,) int64 indices of the (N, 3) float32 points within AT_ORIGIN_M of ``point`` per axis."""
    column = xyz[:, 0]
    close = column > point[0] - AT_ORIGIN_M
    close &= column < point[0] + AT_ORIGIN_M  # two compares: no float temporaries over N
    index = np.flatnonzero(close)
    return index[(np.abs(xyz[index] - point) < AT_ORIGIN_M).all(axis=1)]


def _rigid(pose: np.ndarray, *, path: Path, where: str) -> np.ndarray:
    """``pose`` as (4, 4) float64 if it is a rotation + translation, else ScanReadError."""
    m = np.asarray(pose, dtype=np.float64)
    rigid = (
        m.shape == (4, 4)
        and bool(np.isfinite(m).all())
        and np.allclose(m[3], [0, 0, 0, 1])
        and np.allclose(m[:3, :3].T @ m[:3, :3], np.eye(3), atol=RIGID_TOLERANCE)
    )
    if not rigid:
        raise ScanReadError(
            f"{where} is not a 4×4 rotation + translation (scanner-to-world)",
            path=path,
            hint="last row 0 0 0 1, orthonormal rotation, finite values",
        )
    return m


def _finite_rows(xyz: np.ndarray) -> np.ndarray | None:
    """(N,) bool rows without NaN/Inf, or None when all are (the common case, checked cheaply)."""
    if np.isfinite(xyz.sum()):
        return None
    finite = np.isfinite(xyz).all(axis=1)
    return None if finite.all() else finite


def finish(raw: RawScan, *, path: Path, pose: np.ndarray | None = None) -> Scan:
    """Apply the common rules to ``raw`` and build the Scan (``pose`` overrides the file's)."""
    n_file = len(raw.xyz)
    if n_file == 0:
        raise ScanReadError("the file holds no point", path=path, hint="check the export")
    notes = list(raw.notes)
    keep = _finite_rows(raw.xyz)
    dropped = 0 if keep is None else n_file - int(np.count_nonzero(keep))
    if dropped == n_file:
        raise ScanReadError(
            f"no finite point: all {n_file:,} rows hold NaN or Inf coordinates",
            path=path,
            hint="check the export settings of the scanner software",
        )
    xyz64 = raw.xyz
    if keep is not None:
        xyz64 = xyz64[keep]
        notes.append(f"dropped {dropped:,} rows with NaN/Inf coordinates")

    known = None
    if pose is not None:
        known = _rigid(pose, path=path, where="the pose= argument")
    elif raw.pose is not None:
        known = _rigid(raw.pose, path=path, where="the scanner pose in the file")
    pose_mat = np.eye(4) if known is None else known
    candidate = pose_mat[:3, 3] if known is not None else raw.origin_hint
    offset = _origin(xyz64, candidate, notes)
    xyz = _relative(xyz64, offset)

    near = _near(xyz, (pose_mat[:3, 3] - offset).astype(np.float32))
    if len(near) == len(xyz):
        raise ScanReadError(
            f"every point ({len(near):,}) is at the scanner origin",
            path=path,
            hint="the coordinates are missing, or set the scanner pose (pose= / Scan.with_pose)",
        )
    if len(near):
        notes.append(f"dropped {len(near):,} points at the scanner origin (no direction)")
        far = np.ones(len(xyz), dtype=bool)
        far[near] = False
        xyz = xyz[far]
        keep = far if keep is None else np.flatnonzero(keep)[far]

    def take(arr: np.ndarray | None) -> np.ndarray | None:
        return arr if arr is None or keep is None else arr[keep]

    return Scan(
        xyz=xyz,
        offset=offset,
        pose=pose_mat,
        pose_provenance=None if known is None else "given" if pose is not None else "file",
        intensity=take(raw.intensity),
        rgb=take(raw.rgb),
        labels=take(raw.labels),
        fields={k: v[keep] for k, v in raw.fields.items()} if keep is not None else raw.fields,
        name=raw.name or path.stem,
        source=str(path),
        crs=raw.crs,
        schema=raw.schema,
        report=ReadReport(points_in_file=n_file, dropped_non_finite=dropped, notes=notes),
    )


def check_count(values: np.ndarray, n_points: int, *, what: str, path: Path) -> None:
    """Raise LabelError when a label array does not have one value per point."""
    if len(values) != n_points:
        raise LabelError(
            f"{what} has {len(values):,} labels for {n_points:,} points",
            path=path,
            hint="the label file must belong to this point file, one label per point",
        )


def label_field(names: list[str], opts: ReadOptions, path: Path) -> str | None:
    """The name among ``names`` (a file's per-point properties) that holds the labels:
    ``opts.labels`` if set ("none": None; a name the file lacks: ScanReadError), else the first
    of LABEL_NAMES (case-insensitive)."""
    lowered = {n.lower(): n for n in names}
    if opts.labels is None:
        return next((lowered[c] for c in LABEL_NAMES if c in lowered), None)
    if opts.labels.lower() == LABELS_NONE:
        return None
    if opts.labels.lower() not in lowered:
        raise ScanReadError(
            f"no per-point {opts.labels!r} to read labels from (the file has {', '.join(names)})",
            path=path,
            hint="name one of those with --labels, or --labels none",
        )
    return lowered[opts.labels.lower()]


def labels_from_ids(values: np.ndarray, schema: ClassSchema | None, *, path: Path) -> np.ndarray:
    """(N,) uint8 schema ids from a file's label column that already holds schema ids.

    Non-integer or out-of-range values raise LabelError; with a schema its ids are checked.
    """
    arr = np.asarray(values)
    if arr.dtype == np.uint8:
        ids = arr.copy()
        if schema is not None:
            _check_present(ids, schema, path)
        return ids
    whole = _whole(arr, path)
    if whole.size and (whole.min() < 0 or whole.max() > UNLABELLED):
        outside = (whole < 0) | (whole > UNLABELLED)
        shown, counts = np.unique(whole[outside], return_counts=True)
        raise unknown_ids_error(shown, counts, "0..255", path=path)
    ids = whole.astype(np.uint8)
    if schema is not None:
        _check_present(ids, schema, path)
    return ids


def _check_present(ids: np.ndarray, schema: ClassSchema, path: Path) -> None:
    """schema.check_counts on the ids present in (N,) uint8 ``ids`` (a bincount, not a sort)."""
    counts = np.bincount(ids, minlength=256)
    present = np.flatnonzero(counts)
    schema.check_counts(present, counts[present], path=path)


def _whole(values: np.ndarray, path: Path) -> np.ndarray:
    """(N,) int64 of a label column; LabelError unless whole, finite, non-negative numbers."""
    arr = np.asarray(values)
    if arr.dtype.kind == "f":
        if not np.isfinite(arr).all() or not np.array_equal(arr, np.round(arr)):
            raise LabelError("label values are not whole numbers", path=path)
    elif arr.dtype.kind not in "iub":
        raise LabelError(f"label values have type {arr.dtype}, not integers", path=path)
    return arr.astype(np.int64)


def file_labels(
    values: np.ndarray,
    opts: ReadOptions,
    *,
    own: bool = False,
    stored_schema: str | None = None,
    path: Path,
) -> tuple[np.ndarray, str | None]:
    """(N,) uint8 schema ids and the schema's name, from a PLY/LAS/NPZ/text label column.

    - ``opts.label_map`` (``--label-map``): every id is mapped through it;
    - a file SphereLabel wrote (``own``; ``stored_schema`` the schema it names) holds schema
      ids already;
    - else a schema with a ``source_map`` maps the file's ids through it;
    - else the ids are taken as they are (0..255) and checked against the schema, if any.
    An id that the map lacks, or that the schema lacks, is one LabelError naming the first
    such ids and how many points hold them.
    """
    schema = opts.schema
    if own and opts.label_map is None:
        schema = schema or (load_schema(stored_schema) if stored_schema else None)
        return labels_from_ids(values, schema, path=path), schema.name if schema else None
    mapping = opts.label_map
    what = "the label map"
    if mapping is None and schema is not None and schema.source_map:
        mapping, what = schema.source_map, f"the source_map of schema {schema.name!r}"
    if mapping is None:
        return labels_from_ids(values, schema, path=path), schema.name if schema else None
    ids = apply_label_map(_whole(values, path), mapping, what=what, path=path)
    if schema is not None:
        _check_present(ids, schema, path)
    return ids, schema.name if schema else None


def labels_from_source(
    raw_ids: np.ndarray, schema: ClassSchema, *, path: Path, notes: list[str]
) -> np.ndarray:
    """(N,) uint8 schema ids from a dataset's own ids through ``schema.source_map``.

    Ids the map does not name become 255 (not labelled); how many is added to ``notes``.
    """
    ids = np.asarray(raw_ids, dtype=np.int64)
    try:
        labels = schema.map_source(ids)
    except LabelError as exc:
        raise LabelError(exc.problem, path=path, hint=exc.hint) from None
    if schema.source_map:
        unknown = ~np.isin(ids, np.fromiter(schema.source_map, dtype=np.int64))
        if unknown.any():
            shown = np.unique(ids[unknown])[:10].tolist()
            notes.append(
                f"{int(unknown.sum()):,} labels with ids {shown} not in the {schema.name} "
                "source_map: not labelled (255)"
            )
    return labels


INTENSITY_NAMES = ("intensity", "scalar_intensity", "reflectance", "remission")
LABEL_NAMES = ("label", "class", "classification", "scalar_label", "semantic")
RGB_NAMES = (
    ("red", "green", "blue"),
    ("r", "g", "b"),
    ("diffuse_red", "diffuse_green", "diffuse_blue"),
)


def to_rgb8(red: np.ndarray, green: np.ndarray, blue: np.ndarray) -> np.ndarray:
    """(N, 3) uint8 colours from three channels in 0..255, 0..65535 or float 0..1."""
    rgb = np.column_stack([red, green, blue])
    if rgb.dtype == np.uint8:
        return rgb
    if rgb.dtype.kind == "f":
        finite = np.nan_to_num(rgb, nan=0.0, posinf=0.0, neginf=0.0)
        top = float(finite.max(initial=0.0))
        if top <= 1.0:
            return np.round(finite * 255.0).astype(np.uint8)
        rgb = np.clip(finite, 0, 65535)
    top = int(rgb.max(initial=0))
    if top > 255:
        return (rgb.astype(np.uint32) >> 8).astype(np.uint8)
    return np.clip(rgb, 0, 255).astype(np.uint8)
