"""Registered multi-scan plots to per-scanner pseudo scans (the paper's ForestSemantic step).

A TLS leaves an empty disc on the ground below itself (its blind cone), ringed by the densest
ground returns of the whole plot. ``detect_scanner_centres`` finds those discs in a 2D grid of
the lowest points; ``pseudo_scans`` then gives every point to the nearest centre in xy and
re-centres it on (centre x, centre y, mean z of the plot), so each part can be projected as if
it were one scan taken there.

Detection, step by step (all vectorised on grids):
1. Ground points: the lowest points of coarse cells, levelled by a minimum filter wider than a
   void (the disc's own cells hold only canopy), plus ``ground_band_m``.
2. Ground points per box of ``box_m`` around every cell of a fine grid; a cell is *empty* with
   fewer than ``min_points`` or fewer than ``empty_fraction`` of the plot's dense level (99th
   percentile), so another scanner's sparse, grazing scan lines across a disc do not fill it.
3. Distance transform of the empty cells; local maxima between ``min_radius_m`` and
   ``max_radius_m`` are candidate discs of that radius.
4. A candidate is a scanner when the ring just outside its disc is mostly occupied (the dense
   near-field ring); far-field gaps and stem shadows are not ringed. Non-maximum suppression
   keeps the largest disc of each neighbourhood.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from pydantic import BaseModel, ConfigDict, Field
from scipy import ndimage
from scipy.spatial import cKDTree

from .errors import ConfigError
from .progress import ProgressFn, no_progress
from .scan import Scan


class VoidParams(BaseModel):
    """How scanner voids are found in a registered plot (metres)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    cell_m: float = Field(default=0.1, gt=0, description="occupancy grid cell")
    ground_cell_m: float = Field(default=1.0, gt=0, description="cell of the lowest-point grid")
    ground_window_m: float = Field(
        default=7.0, gt=0, description="minimum-filter width levelling the ground (> a void)"
    )
    ground_band_m: float = Field(default=0.5, gt=0, description="ground = lowest level + band")
    box_m: float = Field(default=0.3, gt=0, description="side of the density counting box")
    empty_fraction: float = Field(
        default=0.15, gt=0, lt=1, description="empty below this share of the dense level"
    )
    min_points: int = Field(default=2, ge=1, description="a box with fewer points is empty")
    min_radius_m: float = Field(default=0.6, gt=0, description="smallest scanner void radius")
    max_radius_m: float = Field(default=4.0, gt=0, description="largest scanner void radius")
    ring_m: float = Field(default=0.4, gt=0, description="width of the ring checked around a void")
    min_ring_fill: float = Field(
        default=0.6, gt=0, le=1, description="occupied share of the ring for a scanner void"
    )
    min_separation_m: float = Field(default=3.0, ge=0, description="closer voids are one")
    max_centres: int | None = Field(default=None, ge=1, description="keep the largest voids")


def ground_points(xyz: np.ndarray, params: VoidParams) -> np.ndarray:
    """(N,) bool: points within ``ground_band_m`` of the levelled lowest-point surface.

    xyz: (N, 3) float64 plot coordinates.
    """
    ij = np.floor((xyz[:, :2] - xyz[:, :2].min(axis=0)) / params.ground_cell_m).astype(np.int64)
    shape = tuple(ij.max(axis=0) + 1)
    flat = ij[:, 0] * shape[1] + ij[:, 1]
    lowest = np.full(shape[0] * shape[1], np.inf)
    np.minimum.at(lowest, flat, xyz[:, 2])
    size = max(int(round(params.ground_window_m / params.ground_cell_m)), 1)
    level = ndimage.minimum_filter(lowest.reshape(shape), size=size, mode="nearest").ravel()
    return xyz[:, 2] <= level[flat] + params.ground_band_m


def detect_scanner_centres(
    xyz: np.ndarray, params: VoidParams | None = None, *, progress: ProgressFn = no_progress
) -> np.ndarray:
    """(K, 2) float64 xy of the scanner voids in a registered plot, largest void first.

    xyz: (N, 3) float64 plot coordinates (world or any common frame; z up).
    Returns an empty (0, 2) array when no void qualifies.
    """
    params = params or VoidParams()
    if params.max_radius_m <= params.min_radius_m:
        raise ConfigError("max_radius_m must be larger than min_radius_m")
    pts = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
    if len(pts) == 0:
        return np.zeros((0, 2))
    ground = pts[ground_points(pts, params), :2]
    progress(0.3, "ground points")
    cell = params.cell_m
    margin = params.max_radius_m + params.ring_m
    origin = ground.min(axis=0) - margin
    ij = np.floor((ground - origin) / cell).astype(np.int64)
    shape = tuple(ij.max(axis=0) + 1 + int(np.ceil(margin / cell)))
    counts = np.zeros(shape)
    np.add.at(counts, (ij[:, 0], ij[:, 1]), 1.0)
    box = 2 * int(round(params.box_m / cell / 2)) + 1
    density = ndimage.uniform_filter(counts, box, mode="constant") * box**2  # points per box
    dense = np.percentile(density[density > 0.5], 99)
    empty = density < max(params.min_points, params.empty_fraction * dense)
    dist = ndimage.distance_transform_edt(empty) * cell
    progress(0.6, "distance transform")
    window = int(np.ceil(2 * params.min_radius_m / cell)) | 1
    peak = (dist == ndimage.maximum_filter(dist, size=window)) & (dist >= params.min_radius_m)
    peak &= dist <= params.max_radius_m
    rows, cols = np.nonzero(peak)
    order = np.argsort(-dist[rows, cols], kind="stable")
    centres: list[np.ndarray] = []
    for r, c in zip(rows[order], cols[order], strict=True):
        xy = origin + (np.array([r, c]) + 0.5) * cell
        if centres and np.min(np.hypot(*(np.asarray(centres) - xy).T)) < params.min_separation_m:
            continue
        if _ring_fill(~empty, r, c, dist[r, c], params) >= params.min_ring_fill:
            centres.append(xy)
            if params.max_centres is not None and len(centres) == params.max_centres:
                break
    progress(1.0, f"{len(centres)} scanner voids")
    return np.asarray(centres, dtype=np.float64).reshape(-1, 2)


def _ring_fill(occupied: np.ndarray, r: int, c: int, radius: float, params: VoidParams) -> float:
    """Occupied share of the cells between ``radius`` and ``radius + ring_m`` from cell (r, c)."""
    cell = params.cell_m
    reach = int(np.ceil((radius + params.ring_m) / cell)) + 1
    r0, r1 = max(r - reach, 0), min(r + reach + 1, occupied.shape[0])
    c0, c1 = max(c - reach, 0), min(c + reach + 1, occupied.shape[1])
    dr, dc = np.ogrid[r0 - r : r1 - r, c0 - c : c1 - c]
    d = np.hypot(dr, dc) * cell
    ring = (d >= radius) & (d < radius + params.ring_m)
    return float(occupied[r0:r1, c0:c1][ring].mean()) if ring.any() else 0.0


def pseudo_scans(
    scan: Scan,
    centres: np.ndarray | None = None,
    *,
    params: VoidParams | None = None,
    keep_fraction: float | None = None,
    centre_z: float | None = None,
    seed: int = 0,
    progress: ProgressFn = no_progress,
) -> list[Scan]:
    """Split a registered plot into one pseudo scan per scanner centre.

    centres: (K, 2) float64 world xy of the scanners, or None to detect them
    (``detect_scanner_centres``). keep_fraction: random share of points kept first (the paper
    keeps 5 %), None for all. centre_z: world height of the pseudo scanners, None for the mean z
    of the (kept) plot as in the paper. Each pseudo scan holds the points nearest to its centre
    in xy, re-centred: its ``xyz`` is relative to (x_k, y_k, z) held in ``offset``, its pose the
    identity at that point, so ``world_xyz()`` is unchanged and ``scanner_xyz()`` is ``xyz``.
    """
    if keep_fraction is not None and not 0 < keep_fraction <= 1:
        raise ConfigError(f"keep_fraction must be in (0, 1], got {keep_fraction}")
    plot = scan
    if keep_fraction is not None and keep_fraction < 1:
        rng = np.random.default_rng(seed)
        keep = np.sort(rng.choice(len(scan), int(round(keep_fraction * len(scan))), replace=False))
        plot = scan.subset(keep)
    world = plot.world_xyz()
    if centres is None:
        centres = detect_scanner_centres(world, params, progress=progress)
        if not len(centres):
            raise ConfigError(
                "no scanner void found in the plot",
                path=scan.source or None,
                hint="give the scanner centres, or loosen VoidParams (min_radius_m, min_ring_fill)",
            )
    centres = np.asarray(centres, dtype=np.float64).reshape(-1, 2)
    z = float(world[:, 2].mean()) if centre_z is None else float(centre_z)
    _, nearest = cKDTree(centres).query(world[:, :2])
    out = []
    for k, (cx, cy) in enumerate(centres):
        part = plot.subset(np.flatnonzero(nearest == k))
        centre = np.array([cx, cy, z])
        pose = np.eye(4)
        pose[:3, 3] = centre
        out.append(
            replace(
                part,
                xyz=(part.world_xyz() - centre).astype(np.float32),
                offset=centre,
                pose=pose,
                pose_provenance="given",  # the centre was chosen (or detected), not scanned
                pose_estimate=None,
                name=f"{scan.name}/pseudo{k}",
                report=replace(
                    part.report,
                    notes=[
                        *part.report.notes,
                        f"pseudo scan {k}: points nearest to xy ({cx:.3f}, {cy:.3f}), "
                        f"scanner at z {z:.3f}",
                    ],
                ),
            )
        )
    return out
