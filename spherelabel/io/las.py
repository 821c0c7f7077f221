"""LAS/LAZ through laspy (+ lazrs for LAZ).

Reading keeps the header's scales and offsets (coordinates are computed in float64 from the
integer records; the header offset is the origin hint when no pose is known), intensity,
colours, return_number/number_of_returns, gps_time, every extra-bytes dimension, and the CRS
(WKT VLR, or ``EPSG:n`` from the GeoTIFF keys). Classification becomes the labels, except in a
foreign file where it is 0 everywhere (ASPRS "never classified"): then there are no labels,
unless asked (``labels="classification"``). ``labels=`` may name an extra-bytes dimension
instead, or ``"none"``. A foreign file's codes (ASPRS 2 ground, 5 high vegetation, 6 building…)
are mapped through the label map or the schema's ``source_map`` (``raw.file_labels``).

Writing uses LAS 1.4 point format 6 (7 with colours), whose 8-bit classification holds every
schema id and 255 (not labelled). Coordinates are stored at 1 mm (``LAS_SCALE_M``) relative to
the scan offset, so a round trip keeps them to 0.5 mm at any offset. Intensity that is not whole
numbers in 0..65535 is stored exactly in an extra float32 dimension and scaled into the standard
field for other viewers. Pose, schema, CRS and whether there are labels go into a SphereLabel
VLR (JSON) and are restored.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, BinaryIO

import laspy
import numpy as np
from laspy.vlrs.known import GeoKeyDirectoryVlr, WktCoordinateSystemVlr

from ..errors import ScanReadError, SphereLabelError
from ..scan import Scan
from ..schemas import load_schema
from .options import ReadOptions, WriteOptions
from .raw import RawScan, file_labels, label_field, to_rgb8

LAS_SCALE_M = 0.001
VLR_USER_ID = "SphereLabel"
VLR_RECORD_ID = 1
EXACT_INTENSITY = "intensity_f32"
_STANDARD_FIELDS = ("return_number", "number_of_returns", "gps_time")
_WKT_STARTS = (
    "PROJCS",
    "GEOGCS",
    "GEOCCS",
    "COMPD_CS",
    "PROJCRS",
    "GEOGCRS",
    "COMPOUNDCRS",
    "BOUNDCRS",
)
_EPSG_KEYS = (3072, 2048)  # ProjectedCSTypeGeoKey, GeographicTypeGeoKey


def _our_metadata(las: laspy.LasData) -> dict[str, Any] | None:
    for vlr in las.header.vlrs:
        if vlr.user_id == VLR_USER_ID and vlr.record_id == VLR_RECORD_ID:
            return dict(json.loads(vlr.record_data.decode("utf-8")))
    return None


def _crs(las: laspy.LasData) -> str | None:
    for vlr in las.header.vlrs:
        if isinstance(vlr, WktCoordinateSystemVlr) and vlr.string.strip("\0 "):
            return str(vlr.string.strip("\0 "))
        if isinstance(vlr, GeoKeyDirectoryVlr):
            for key in vlr.geo_keys:
                if (
                    key.id in _EPSG_KEYS
                    and key.tiff_tag_location == 0
                    and 1024 <= key.value_offset < 32767
                ):
                    return f"EPSG:{key.value_offset}"
    return None


def check_signature(path: Path) -> None:
    """ScanReadError unless the file starts with the LAS signature (LAZ too)."""
    with path.open("rb") as fh:
        signature = fh.read(4)
    if signature != b"LASF":
        raise ScanReadError(
            f"wrong header: a LAS/LAZ file starts with 'LASF', this one with {signature!r}",
            path=path,
            hint="the file is not LAS/LAZ or is damaged",
        )


def _open(path: Path) -> laspy.LasData:
    check_signature(path)
    try:
        return laspy.read(path)
    except Exception as exc:  # laspy, lazrs and numpy all raise on damaged files
        raise ScanReadError(f"damaged or truncated LAS/LAZ file: {exc}", path=path) from None


def read(path: Path, opts: ReadOptions) -> list[RawScan]:
    las = _open(path)
    header = las.header
    points = las.points
    n = len(points)
    if n == 0:
        raise ScanReadError("the LAS file holds no point", path=path)
    xyz = np.empty((n, 3), dtype=np.float64)
    for i, axis in enumerate("XYZ"):
        np.multiply(points.array[axis], header.scales[i], out=xyz[:, i])
        xyz[:, i] += header.offsets[i]
    ours = _our_metadata(las)
    raw = RawScan(xyz=xyz, origin_hint=np.asarray(header.offsets, dtype=np.float64))
    raw.crs = ours.get("crs") if ours else _crs(las)
    if ours and ours.get("pose") is not None:
        raw.pose = np.asarray(ours["pose"], dtype=np.float64).reshape(4, 4)

    dims = set(las.point_format.dimension_names)
    extra = list(las.point_format.extra_dimension_names)
    if EXACT_INTENSITY in extra:
        raw.intensity = np.asarray(las[EXACT_INTENSITY], dtype=np.float32)
    else:
        intensity = np.asarray(las.intensity)
        if intensity.any():
            raw.intensity = intensity.astype(np.float32)
        else:
            raw.notes.append("intensity is 0 everywhere: treated as absent")
    if {"red", "green", "blue"} <= dims:
        raw.rgb = to_rgb8(np.asarray(las.red), np.asarray(las.green), np.asarray(las.blue))

    asked = None if opts.labels is None else label_field(["classification", *extra], opts, path)
    if asked is not None and asked != "classification":
        raw.labels, raw.schema = file_labels(np.asarray(las[asked]), opts, path=path)
    elif opts.labels is None or asked == "classification":
        classification = np.asarray(las.classification)
        has_labels = ours.get("labels", True) if ours else bool(classification.any())
        if has_labels or asked:
            stored = ours.get("schema") if ours else None
            raw.labels, raw.schema = file_labels(
                classification, opts, own=ours is not None, stored_schema=stored, path=path
            )
        elif not ours:
            raw.notes.append("classification is 0 everywhere (never classified): no labels")
    for name in _STANDARD_FIELDS:
        if name in dims and (values := np.asarray(las[name])).any():
            raw.fields[name] = values
    for name in extra:
        if name not in (EXACT_INTENSITY, asked):
            raw.fields[name] = np.asarray(las[name])
    return [raw]


def _needs_exact(intensity: np.ndarray) -> bool:
    """True unless ``intensity`` is whole numbers in 0..65535 (what the standard field holds)."""
    if intensity.size == 0:
        return False
    in_range = intensity.min() >= 0 and intensity.max() <= 65535
    return not (in_range and np.array_equal(intensity, np.round(intensity)))


def _set_intensity(las: laspy.LasData, intensity: np.ndarray) -> None:
    """The standard field (scaled to 0..65535 when not exact) and, if needed, the exact copy."""
    if not _needs_exact(intensity):
        las.intensity = intensity.astype(np.uint16)
        return
    lo, hi = float(intensity.min()), float(intensity.max())
    span = hi - lo if hi > lo else 1.0
    las.intensity = np.round((intensity - lo) / span * 65535).astype(np.uint16)
    las[EXACT_INTENSITY] = intensity.astype(np.float32)


def write(scan: Scan, fh: BinaryIO, opts: WriteOptions) -> None:
    point_format = 7 if scan.rgb is not None else 6
    header = laspy.LasHeader(version="1.4", point_format=point_format)
    header.scales = np.full(3, LAS_SCALE_M)
    header.offsets = scan.offset
    extra = {k: v for k, v in scan.fields.items() if k not in _STANDARD_FIELDS}
    if scan.intensity is not None and _needs_exact(scan.intensity):
        header.add_extra_dim(laspy.ExtraBytesParams(EXACT_INTENSITY, "f4", "exact intensity"))
    for name, arr in extra.items():
        kind = "u1" if arr.dtype.kind == "b" else arr.dtype.str.lstrip("<>|=")
        header.add_extra_dim(laspy.ExtraBytesParams(name, kind))

    meta: dict[str, Any] = {
        "schema": None,
        "crs": scan.crs,
        "pose": None,
        "labels": scan.labels is not None,
    }
    if not np.array_equal(scan.pose, np.eye(4)):
        meta["pose"] = scan.pose.ravel().tolist()
    schema = opts.schema or (load_schema(scan.schema) if scan.schema else None)
    if scan.labels is not None and schema is not None:
        meta["schema"] = schema.name
    header.vlrs.append(
        laspy.VLR(VLR_USER_ID, VLR_RECORD_ID, "scan metadata", json.dumps(meta).encode("utf-8"))
    )
    if scan.crs and scan.crs.lstrip().upper().startswith(_WKT_STARTS):
        header.vlrs.append(WktCoordinateSystemVlr(scan.crs))
        header.global_encoding.wkt = True

    las = laspy.LasData(header)
    ints = np.round(scan.xyz.astype(np.float64) / LAS_SCALE_M)
    if ints.size and np.abs(ints).max() >= 2**31:
        raise SphereLabelError(
            "cannot write LAS: the scan spans more than 2,000 km around its offset at 1 mm",
            path=scan.source,
        )
    las.X, las.Y, las.Z = (ints[:, i].astype(np.int32) for i in range(3))
    if scan.intensity is not None:
        _set_intensity(las, scan.intensity)
    if scan.rgb is not None:
        wide = scan.rgb.astype(np.uint16) * 257
        las.red, las.green, las.blue = wide[:, 0], wide[:, 1], wide[:, 2]
    if scan.labels is not None:
        las.classification = scan.labels
    for name in _STANDARD_FIELDS:
        if name in scan.fields:
            las[name] = scan.fields[name]
    for name, arr in extra.items():
        las[name] = arr.astype(np.uint8) if arr.dtype.kind == "b" else arr
    las.write(fh, do_compress=opts.compress)
