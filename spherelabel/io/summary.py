"""What ``spherelabel info`` shows of a scan: counts, fields, extent, geometry, the default grid."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..projection import GridParams
from ..scan import UNLABELLED, Scan
from ..schemas import ClassSchema, load_schema


def _stats(values: np.ndarray) -> dict[str, float]:
    if values.size == 0:
        return {}
    p = np.percentile(values, [0, 1, 50, 99, 100])
    return {
        "min": float(p[0]),
        "p1": float(p[1]),
        "median": float(p[2]),
        "p99": float(p[3]),
        "max": float(p[4]),
    }


def _label_counts(scan: Scan, schema: ClassSchema | None) -> dict[str, Any] | None:
    if scan.labels is None:
        return None
    counts = np.bincount(scan.labels, minlength=256)
    if schema is None and scan.schema:
        schema = load_schema(scan.schema)
    names = schema.names if schema else []
    classes = {
        (names[i] if i < len(names) else str(i)): int(counts[i])
        for i in np.flatnonzero(counts)
        if i != UNLABELLED
    }
    return {"schema": scan.schema, "classes": classes, "unlabelled": int(counts[UNLABELLED])}


def field_types(scan: Scan) -> dict[str, str]:
    """Name -> dtype (and width) of every per-point array the scan holds."""
    out = {"xyz": "float32 ×3"}
    if scan.intensity is not None:
        out["intensity"] = str(scan.intensity.dtype)
    if scan.rgb is not None:
        out["rgb"] = "uint8 ×3"
    if scan.labels is not None:
        out["labels"] = "uint8"
    out.update({k: str(v.dtype) for k, v in scan.fields.items()})
    return out


def summarize(
    scan: Scan, grid: GridParams | None = None, *, schema: ClassSchema | None = None
) -> dict[str, Any]:
    """A JSON-ready description of ``scan`` and of the grid ``grid`` (default: the paper's).

    ``schema``: the loaded class schema of the labels (else the built-in one ``scan.schema``
    names).
    """
    grid = grid or GridParams.model_validate({})
    local = scan.scanner_xyz().astype(np.float64)
    rng = np.sqrt(np.einsum("ij,ij->i", local, local))
    zenith = np.degrees(np.arccos(np.clip(local[:, 2] / np.maximum(rng, 1e-12), -1.0, 1.0)))
    if grid.inverted:
        zenith = 180.0 - zenith
    inside = (zenith >= grid.zenith_min_deg) & (zenith <= grid.zenith_max_deg)
    above = int(np.count_nonzero(zenith < grid.zenith_min_deg))
    below = int(np.count_nonzero(zenith > grid.zenith_max_deg))
    lo = scan.xyz.min(axis=0).astype(np.float64) + scan.offset
    hi = scan.xyz.max(axis=0).astype(np.float64) + scan.offset
    h, w = grid.shape
    return {
        "name": scan.name,
        "source": scan.source,
        "points": len(scan),
        "points_in_file": scan.report.points_in_file,
        "dropped_non_finite": scan.report.dropped_non_finite,
        "notes": list(scan.report.notes),
        "fields": field_types(scan),
        "labels": _label_counts(scan, schema),
        "bbox_min": lo.tolist(),
        "bbox_max": hi.tolist(),
        "offset": scan.offset.tolist(),
        "pose": scan.pose.tolist(),
        "pose_is_identity": bool(np.array_equal(scan.pose, np.eye(4))),
        "pose_provenance": scan.pose_provenance,
        "pose_estimate": scan.pose_estimate,
        "scanner_position": scan.scanner_position.tolist(),
        "range_m": _stats(rng),
        "zenith_deg": _stats(zenith),
        "crs": scan.crs,
        "grid": {
            "step_v_deg": grid.step_v_deg,
            "step_h_deg": grid.step_h_deg,
            "zenith_min_deg": grid.zenith_min_deg,
            "zenith_max_deg": grid.zenith_max_deg,
            "shape": [h, w],
            "pixels": h * w,
            "points_inside": int(inside.sum()),
            "fraction_inside": float(inside.mean()) if len(scan) else 0.0,
            "off_grid": above + below,
            "above": above,
            "below": below,
        },
    }
