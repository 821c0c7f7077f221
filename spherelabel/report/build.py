"""``build_report``: read a ``ReportSource`` once, write ``index.html``, ``report.json`` and PNGs.

Sections: overview, dataset statistics (class counts in points and pixels, point density against
range and height, density maps, local roughness per class), feature correlation, segmentation
(per-class IoU, confusion matrix), uncertainty against errors (precision–recall, AUPRC),
calibration, 3D refinement (class histograms before/after, 2D scores of the refined masks) and
annotation effort. A section whose input is missing says which option provides it.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, get_args

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from ..features import FeatureParams
from ..io.atomic import atomic_output
from ..progress import ProgressFn, no_progress
from ..projection import GridParams
from ..schemas import ClassSchema
from .dataset import ROUGHNESS, PixelDensity, class_counts, pixel_density, roughness
from .evaluation import Evaluation
from .sections import render_page
from .source import Missing, ReportSource, ScanRecord


class ReportParams(BaseModel):
    """What the report computes (saved in report.json)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    roughness: FeatureParams = ROUGHNESS
    compute_roughness: bool = True
    bins: int = Field(default=20, ge=2, description="range and height bins")
    density_maps: int = Field(default=2, ge=0, description="scans whose density map is drawn")
    calibration_bins: int = Field(default=15, ge=2)


@dataclass
class Collected:
    """Everything gathered in the one pass over the scans."""

    schema: ClassSchema
    scans: list[dict[str, Any]] = field(default_factory=list)
    pixel_counts: np.ndarray | None = None
    point_counts: np.ndarray | None = None
    scans_without_points: list[str] = field(default_factory=list)
    density: list[PixelDensity] = field(default_factory=list)
    density_maps: list[tuple[str, np.ndarray, GridParams]] = field(default_factory=list)
    roughness: dict[int, list[np.ndarray]] = field(default_factory=dict)
    correlation: dict[tuple[str, ...], list[np.ndarray]] = field(default_factory=dict)
    prediction: Evaluation | None = None
    refined: Evaluation | None = None
    refined_prediction: Evaluation | None = None
    histogram_before: dict[str, int] = field(default_factory=dict)
    histogram_after: dict[str, int] = field(default_factory=dict)
    refined_scans: int = 0
    hints: dict[str, str] = field(default_factory=dict)  # ReportSource.missing of each input


def _add(total: np.ndarray | None, counts: np.ndarray) -> np.ndarray:
    return counts.copy() if total is None else total + counts


def _collect_scan(c: Collected, rec: ScanRecord, source: ReportSource, p: ReportParams) -> None:
    schema = c.schema
    k = schema.num_classes
    proj = rec.projected
    grid = GridParams.parse(proj.manifest["grid"], source=rec.name)
    truth = proj.labels
    void = ~proj.valid
    row: dict[str, Any] = {
        "scan": rec.name,
        "grid": f"{grid.shape[0]} × {grid.shape[1]}",
        "step_deg": grid.step_v_deg,
        "pixels_with_points": int(proj.valid.sum()),
        "labelled_pixels": None if truth is None else int(((truth != 255) & ~void).sum()),
    }
    if truth is not None:
        c.pixel_counts = _add(c.pixel_counts, class_counts(truth, k))
    c.density.append(pixel_density(proj, grid))
    if len(c.density_maps) < p.density_maps:
        c.density_maps.append((rec.name, np.asarray(proj.density), grid))
    points = source.points(rec)
    row["points"] = None if points is None else len(points.xyz)
    if points is None or points.labels is None:
        c.scans_without_points.append(rec.name)
    else:
        c.point_counts = _add(c.point_counts, class_counts(points.labels, k))
        if p.compute_roughness:
            rough = roughness(points.xyz, p.roughness)
            for cls in np.unique(points.labels):
                if cls < k:
                    c.roughness.setdefault(int(cls), []).append(rough[points.labels == cls])
    if rec.correlation is not None:
        channels = tuple(rec.correlation["channels"])
        c.correlation.setdefault(channels, []).append(np.asarray(rec.correlation["matrix"]))
    if rec.prediction is not None and truth is not None:
        c.prediction = c.prediction or Evaluation(k, schema.void)
        c.prediction.add_prediction(rec.name, truth, void, rec.prediction)
    if rec.refined is not None:
        c.refined_scans += 1
        for key, target in (
            ("histogram_before", c.histogram_before),
            ("histogram_after", c.histogram_after),
        ):
            for name, n in rec.refined.summary.get(key, {}).items():
                target[name] = target.get(name, 0) + int(n)
        if rec.refined.mask is not None and truth is not None:
            c.refined = c.refined or Evaluation(k, schema.void)
            c.refined.add(rec.name, truth, rec.refined.mask)
            if rec.prediction is not None:
                c.refined_prediction = c.refined_prediction or Evaluation(k, schema.void)
                c.refined_prediction.add(rec.name, truth, rec.prediction.pseudo_label)
    c.scans.append(row)


def collect(
    source: ReportSource, params: ReportParams, progress: ProgressFn = no_progress
) -> Collected:
    c = Collected(source.schema, hints={k: source.missing(k) for k in get_args(Missing)})
    for i, rec in enumerate(source.scans()):
        _collect_scan(c, rec, source, params)
        progress(0.8 * (i + 1) / (i + 2), f"read {rec.name}")
    return c


def build_report(
    source: ReportSource,
    out_dir: str | Path,
    params: ReportParams | None = None,
    *,
    progress: ProgressFn = no_progress,
) -> Path:
    """Write the report of ``source`` into ``out_dir``; returns the path of index.html."""
    params = params or ReportParams()
    out = Path(out_dir)
    (out / "img").mkdir(parents=True, exist_ok=True)
    collected = collect(source, params, progress)
    progress(0.85, "figures")
    events = source.events()
    page, numbers = render_page(collected, events, source, params, out)
    numbers["params"] = params.model_dump()
    numbers["inputs"] = source.describe()
    with atomic_output(out / "report.json") as fh:
        fh.write(json.dumps(numbers, indent=1, default=_json_default).encode("utf-8"))
    path = page.write(out / "index.html")
    progress(1.0, "report written")
    return path


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")
