"""Dataset statistics: class counts, point density against range and height, local roughness.

- Class counts in pixels come from the ground-truth mask (each pixel its winning point's class),
  in points from the scan's per-point labels (when the scan file can be read).
- Point density per pixel with a return is the points in the pixel over the area the pixel covers
  at the winner's range on a surface facing the scanner, ``n / (r² sin θ Δθ Δφ)`` (points/m²), an
  upper bound for oblique surfaces. Height is relative to the scanner, ``r cos θ`` (negated on an
  inverted grid).
- Local roughness (the paper's Table mangrove_noise_vs_class) is ``sqrt(λ_min)`` of the local
  covariance, the standard deviation of the neighbours' distances to their best-fit plane, with
  the paper's radius neighbourhood (0.06 m, capped at the nearest 60 points); points with fewer
  than 10 neighbours (itself included) are excluded and counted: three or four points always fit
  a plane (almost) exactly, so tiny neighbourhoods would report a roughness near 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..features import FeatureParams, compute_features
from ..projected import ProjectedScan
from ..projection import GridParams, pixel_angles
from ..scan import UNLABELLED

ROUGHNESS = FeatureParams(radius=0.06, max_neighbors=60, min_neighbors=10)


def class_counts(labels: np.ndarray, num_classes: int) -> np.ndarray:
    """(K + 1,) int64: counts of class ids 0..K-1, then the unlabelled (255) count."""
    counts = np.bincount(np.asarray(labels, dtype=np.int64).ravel(), minlength=256)
    return np.concatenate([counts[:num_classes], [counts[UNLABELLED]]]).astype(np.int64)


@dataclass
class PixelDensity:
    """Per pixel with a return: range (m), height above the scanner (m), density (points/m²)."""

    range_m: np.ndarray
    height_m: np.ndarray
    density: np.ndarray


def pixel_density(projected: ProjectedScan, grid: GridParams) -> PixelDensity:
    """Point density of the pixels with a return (see the module docstring)."""
    valid = (projected.density > 0) & (projected.range > 0)
    rows, cols = np.nonzero(valid)
    theta, _ = pixel_angles(rows, cols, grid)
    r = projected.range[valid].astype(np.float64)
    area = r**2 * np.sin(theta) * math.radians(grid.step_v_deg) * math.radians(grid.step_h_deg)
    density = projected.density[valid] / np.maximum(area, 1e-12)
    height = r * np.cos(theta) * (-1.0 if grid.inverted else 1.0)
    return PixelDensity(r, height, density)


@dataclass
class Binned:
    """Statistics of ``y`` in bins of ``x``: centres, count, median, Q25, Q75 (NaN if empty)."""

    centres: np.ndarray
    count: np.ndarray
    median: np.ndarray
    q25: np.ndarray
    q75: np.ndarray

    def to_dict(self) -> dict[str, list[float | None]]:
        def clean(a: np.ndarray) -> list[float | None]:
            return [None if not np.isfinite(v) else float(v) for v in a]

        return {
            "centres": clean(self.centres),
            "count": [int(c) for c in self.count],
            "median": clean(self.median),
            "q25": clean(self.q25),
            "q75": clean(self.q75),
        }


def binned(x: np.ndarray, y: np.ndarray, bins: int = 20) -> Binned:
    """Median and quartiles of ``y`` in ``bins`` equal-width bins of ``x`` (finite pairs only)."""
    keep = np.isfinite(x) & np.isfinite(y)
    x, y = x[keep], y[keep]
    if x.size == 0:
        empty = np.zeros(0)
        return Binned(empty, np.zeros(0, np.int64), empty, empty, empty)
    lo, hi = float(x.min()), float(x.max())
    edges = np.linspace(lo, hi if hi > lo else lo + 1.0, bins + 1)
    idx = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, bins - 1)
    order = np.argsort(idx, kind="stable")
    splits = np.split(y[order], np.cumsum(np.bincount(idx, minlength=bins))[:-1])
    stats = np.full((3, bins), np.nan)
    for b, part in enumerate(splits):
        if part.size:
            stats[:, b] = np.quantile(part, [0.5, 0.25, 0.75])
    return Binned(
        (edges[:-1] + edges[1:]) / 2,
        np.array([p.size for p in splits], dtype=np.int64),
        stats[0],
        stats[1],
        stats[2],
    )


def roughness(xyz: np.ndarray, params: FeatureParams = ROUGHNESS) -> np.ndarray:
    """(N,) float32 local roughness in metres, ``sqrt(λ_min)``; NaN with too few neighbours.

    xyz: (N, 3) float32 points in the scanner frame.
    """
    features = compute_features(xyz, params)
    lam = features.eigenvalues[:, 0].astype(np.float64)
    out = np.sqrt(np.clip(lam, 0.0, None))
    out[~features.valid] = np.nan
    return out.astype(np.float32)


def roughness_table(values: dict[int, list[np.ndarray]], names: list[str]) -> list[dict[str, Any]]:
    """Per class with points: median, Q25, Q75 and P95 roughness (cm; None when every point is
    excluded), excluded (NaN) and total points. ``values`` maps a class id to its points'
    roughness arrays (metres)."""
    rows: list[dict[str, Any]] = []
    for cls in sorted(values):
        v = np.concatenate(values[cls]) if values[cls] else np.zeros(0, np.float32)
        finite = v[np.isfinite(v)] * 100.0
        q = np.quantile(finite, [0.5, 0.25, 0.75, 0.95]) if finite.size else [math.nan] * 4
        stat = [None if math.isnan(float(v)) else float(v) for v in q]
        rows.append(
            {
                "label": cls,
                "class": names[cls] if cls < len(names) else str(cls),
                "median_cm": stat[0],
                "q25_cm": stat[1],
                "q75_cm": stat[2],
                "p95_cm": stat[3],
                "excluded": int(v.size - finite.size),
                "points": int(v.size),
            }
        )
    return rows
