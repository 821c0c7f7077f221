"""Spherical (equirectangular) projection of a scan onto a zenith × azimuth grid.

For a point (x, y, z) in the scanner frame (paper, Stage 1):

    θ = arccos(z / r),   φ = atan2(y, x) mod 2π,
    i = ⌊(θ − θmin) / Δθ⌋,   j = ⌊((φ − φ0) mod 2π) / Δφ⌋.

Conventions
- Rows grow with the zenith angle (row 0 looks up), columns with the azimuth from
  ``azimuth_origin_deg``, counter-clockwise seen from above (atan2 order).
- The zenith range is closed, [θmin, θmax]: θ = θmax falls in the last row (the nadir of a full
  0–180° grid is inside). Points outside it, at r = 0 or non-finite, are flagged
  (``inside`` False, ``pixel`` -1) and never clipped into a border row.
- Azimuth is periodic: φ that rounds to exactly 2π after the mod maps to column 0, never W, and
  column 0 neighbours column W−1 (``wrap_columns``).
- ``inverted=True`` is a scanner mounted upside down: the zenith is measured from −z
  (θ = arccos(−z / r)); the azimuth is unchanged, so the image is the upright one seen through a
  mirror in the horizontal plane.
- Each pixel keeps every point that falls in it, ordered by range: the nearest is the winner
  (rank 0), ties broken by the lower point index so the result is deterministic.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numba as nb
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from .errors import ConfigError
from .kernel_cache import ensure_fresh

ensure_fresh()  # before a kernel is loaded from numba's cache (kernel_cache)


class GridParams(BaseModel):
    """The spherical grid. Defaults: 0.25° steps over zenith 45–180° → 540 × 1440 (paper)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    step_v_deg: float = Field(0.25, gt=0, le=90, description="zenith step Δθ (degrees)")
    step_h_deg: float = Field(0.25, gt=0, le=180, description="azimuth step Δφ (degrees)")
    zenith_min_deg: float = Field(45.0, ge=0, lt=180, description="θmin (degrees from +z)")
    zenith_max_deg: float = Field(180.0, gt=0, le=180, description="θmax (degrees from +z)")
    azimuth_origin_deg: float = Field(0.0, ge=-360, le=360, description="φ of column 0's left edge")
    inverted: bool = Field(False, description="scanner upside down: zenith measured from -z")

    @model_validator(mode="after")
    def _check(self) -> GridParams:
        if self.zenith_max_deg <= self.zenith_min_deg:
            raise ValueError("zenith_max_deg must be larger than zenith_min_deg")
        cols = 360.0 / self.step_h_deg
        if abs(cols - round(cols)) > 1e-6:
            raise ValueError("step_h_deg must divide 360 (the azimuth wraps around)")
        return self

    @classmethod
    def parse(cls, data: dict[str, Any], *, source: str | None = None) -> GridParams:
        """Validate a config mapping; bad values raise ConfigError (one line for the user)."""
        try:
            return cls.model_validate(data)
        except ValidationError as exc:
            first = exc.errors()[0]
            where = ".".join(str(p) for p in first["loc"]) or "grid"
            raise ConfigError(f"grid {where}: {first['msg']}", path=source) from None

    @classmethod
    def covering(
        cls, xyz: np.ndarray, step_v_deg: float = 0.25, step_h_deg: float = 0.25, **kw: Any
    ) -> GridParams:
        """The grid whose zenith range covers every point of (N, 3) scanner-frame ``xyz``
        (``auto_zenith_range``); other fields from ``kw`` (``inverted``, ``azimuth_origin_deg``).
        """
        lo, hi = auto_zenith_range(xyz, step_v_deg, inverted=bool(kw.get("inverted", False)))
        return cls.parse(
            {
                "step_v_deg": step_v_deg,
                "step_h_deg": step_h_deg,
                "zenith_min_deg": lo,
                "zenith_max_deg": hi,
                **kw,
            }
        )

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W): rows cover the zenith range (last partial step included), columns 360°."""
        rows = (self.zenith_max_deg - self.zenith_min_deg) / self.step_v_deg
        h = max(1, math.ceil(rows - 1e-9))
        return h, int(round(360.0 / self.step_h_deg))


@dataclass
class Projection:
    """Both index maps of one scan on one grid.

    Attributes:
        winner: (H, W) int64 index of the nearest point in each pixel; -1 = no point.
        pixel: (N, 2) int32 (row, col) of each point; -1 where outside the grid.
        inside: (N,) bool, False for points outside the zenith range, at r = 0 or non-finite.
        rank: (N,) int32 position of the point in its pixel by range (0 = winner); -1 outside.
        density: (H, W) int32 number of points per pixel.
        range_m: (N,) float32 distance to the scanner (every point, inside or not; NaN when
            non-finite).
        winner_range: (H, W) float32 range of the winner; 0 where no point.
        grid: the grid used.
        above_count: points above the zenith range (θ < θmin), off the grid.
        below_count: points below it (θ > θmax), off the grid.
    """

    winner: np.ndarray
    pixel: np.ndarray
    inside: np.ndarray
    rank: np.ndarray
    density: np.ndarray
    range_m: np.ndarray
    winner_range: np.ndarray
    grid: GridParams
    above_count: int = 0
    below_count: int = 0

    @classmethod
    def from_index_maps(
        cls,
        winner: np.ndarray,
        pixel: np.ndarray,
        winner_range: np.ndarray,
        xyz: np.ndarray,
        grid: GridParams,
    ) -> Projection:
        """The projection a projected folder (or a scan's stored artefacts) holds, rebuilt for
        the same points without projecting them again.

        Args:
            winner: (H, W) int64 stored winner map; -1 = no point.
            pixel: (N, 2) int32 stored (row, col) per point; -1 = outside the grid.
            winner_range: (H, W) float32 stored range of each winner (m); 0 = no point.
            xyz: (N, 3) float32 scanner-frame points, in the order ``pixel`` was made from.
            grid: the grid the maps are on.

        ``rank`` is not stored: 0 for each winner, 1 for the other points of a pixel, -1 outside;
        the off-grid counts above and below are not known (0).
        """
        if winner.shape != grid.shape or pixel.shape != (len(xyz), 2):
            raise ValueError(
                f"index maps {winner.shape}/{pixel.shape} do not fit {grid.shape} and "
                f"{len(xyz)} points"
            )
        inside = pixel[:, 0] >= 0
        rank = np.where(inside, 1, -1).astype(np.int32)
        rank[winner[winner >= 0]] = 0
        density = np.zeros(grid.shape, np.int32)
        np.add.at(density, (pixel[inside, 0], pixel[inside, 1]), 1)
        range_m = np.linalg.norm(np.asarray(xyz, np.float64), axis=1).astype(np.float32)
        return cls(
            winner=np.asarray(winner, np.int64),
            pixel=np.asarray(pixel, np.int32),
            inside=inside,
            rank=rank,
            density=density,
            range_m=range_m,
            winner_range=np.asarray(winner_range, np.float32),
            grid=grid,
        )

    @property
    def shape(self) -> tuple[int, int]:
        return self.grid.shape

    @property
    def outside_count(self) -> int:
        """Points not on the grid: off its zenith range, at r = 0 or non-finite."""
        return int(len(self.inside) - np.count_nonzero(self.inside))

    @property
    def off_grid_count(self) -> int:
        """Points with a direction that falls outside the grid's zenith range."""
        return self.above_count + self.below_count

    def off_grid_summary(self) -> dict[str, Any]:
        """JSON-ready account of the points the grid does not hold (CLI line, manifest, stats).

        ``off_grid`` = ``above`` + ``below`` the zenith range; ``no_direction`` = at the scanner
        (r = 0) or non-finite; ``fraction`` = off_grid / points.
        """
        n = len(self.inside)
        off = self.off_grid_count
        return {
            "points": n,
            "on_grid": int(np.count_nonzero(self.inside)),
            "off_grid": off,
            "above": self.above_count,
            "below": self.below_count,
            "no_direction": self.outside_count - off,
            "fraction": off / n if n else 0.0,
            "zenith_min_deg": self.grid.zenith_min_deg,
            "zenith_max_deg": self.grid.zenith_max_deg,
        }

    def off_grid_line(self) -> str | None:
        """One line for the user when points fell off the zenith range, else None."""
        if not self.off_grid_count:
            return None
        g = self.grid
        where = []
        if self.above_count:
            where.append(f"{self.above_count:,} above {g.zenith_min_deg:g}°")
        if self.below_count:
            where.append(f"{self.below_count:,} below {g.zenith_max_deg:g}°")
        share = 100 * self.off_grid_count / len(self.inside)
        return (
            f"{self.off_grid_count:,} points ({share:.1f} %) fell outside the zenith range "
            f"{g.zenith_min_deg:g}–{g.zenith_max_deg:g}° ({', '.join(where)}); "
            "widen it with --zenith auto|full|MIN,MAX"
        )


@nb.njit(cache=True, inline="always")
def _angles_of(x: float, y: float, z: float, inverted: bool) -> tuple[float, float]:
    r = math.sqrt(x * x + y * y + z * z)
    theta = math.acos(min(max((-z if inverted else z) / r, -1.0), 1.0)) if r > 0 else math.nan
    phi = math.atan2(y, x) % (2 * math.pi)
    if phi >= 2 * math.pi:  # the mod of a tiny negative angle rounds up to 2π
        phi = 0.0
    return theta, phi


@nb.njit(cache=True, inline="always")
def _pixel_from_angles(
    theta: float, phi: float, t0: float, t1: float, dv: float, h: int, a0: float, dh: float, w: int
) -> tuple[int, int]:
    if not (theta >= t0 and theta <= t1):  # also False for NaN
        return -1, -1
    row = min(int(math.floor((theta - t0) / dv)), h - 1)
    col = int(math.floor(((phi - a0) % (2 * math.pi)) / dh))
    if col >= w:  # φ rounding up to 2π belongs to column 0
        col = 0
    return row, col


@nb.njit(cache=True, parallel=True)
def _angles_kernel(xyz: np.ndarray, inverted: bool) -> tuple[np.ndarray, np.ndarray]:
    n = xyz.shape[0]
    theta = np.empty(n, dtype=np.float64)
    phi = np.empty(n, dtype=np.float64)
    for i in nb.prange(n):
        x, y, z = np.float64(xyz[i, 0]), np.float64(xyz[i, 1]), np.float64(xyz[i, 2])
        theta[i], phi[i] = _angles_of(x, y, z, inverted)
    return theta, phi


@nb.njit(cache=True, parallel=True)
def _pixel_kernel(
    theta: np.ndarray,
    phi: np.ndarray,
    t0: float,
    t1: float,
    dv: float,
    h: int,
    a0: float,
    dh: float,
    w: int,
) -> tuple[np.ndarray, np.ndarray]:
    n = theta.shape[0]
    row = np.empty(n, dtype=np.int32)
    col = np.empty(n, dtype=np.int32)
    for i in nb.prange(n):
        row[i], col[i] = _pixel_from_angles(theta[i], phi[i], t0, t1, dv, h, a0, dh, w)
    return row, col


@nb.njit(cache=True, parallel=True)
def _project_kernel(
    xyz: np.ndarray,
    inverted: bool,
    t0: float,
    t1: float,
    dv: float,
    h: int,
    a0: float,
    dh: float,
    w: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per point: (N, 2) int32 pixel, (N,) int64 flat pixel id (-1 outside), (N,) float32 range."""
    n = xyz.shape[0]
    pixel = np.empty((n, 2), dtype=np.int32)
    flat = np.empty(n, dtype=np.int64)
    range_m = np.empty(n, dtype=np.float32)
    for i in nb.prange(n):
        x, y, z = np.float64(xyz[i, 0]), np.float64(xyz[i, 1]), np.float64(xyz[i, 2])
        theta, phi = _angles_of(x, y, z, inverted)
        row, col = _pixel_from_angles(theta, phi, t0, t1, dv, h, a0, dh, w)
        pixel[i, 0] = row
        pixel[i, 1] = col
        flat[i] = row * w + col if row >= 0 else -1
        range_m[i] = math.sqrt(x * x + y * y + z * z)
    return pixel, flat, range_m


def _grid_args(grid: GridParams) -> tuple[float, float, float, int, float, float, int]:
    h, w = grid.shape
    return (
        math.radians(grid.zenith_min_deg),
        math.radians(grid.zenith_max_deg),
        math.radians(grid.step_v_deg),
        h,
        math.radians(grid.azimuth_origin_deg),
        math.radians(grid.step_h_deg),
        w,
    )


def angles(xyz: np.ndarray, grid: GridParams | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Zenith θ and azimuth φ (radians, float64) of (N, 3) scanner-frame points.

    θ in [0, π] (from −z when ``grid.inverted``), NaN at r = 0 or for non-finite points;
    φ = atan2(y, x) mod 2π in [0, 2π) (raw, before the grid's azimuth origin).
    """
    pts = np.ascontiguousarray(xyz, dtype=np.float32).reshape(-1, 3)
    return _angles_kernel(pts, bool(grid is not None and grid.inverted))


def auto_zenith_range(
    xyz: np.ndarray, step_v_deg: float, *, inverted: bool = False
) -> tuple[float, float]:
    """(θmin, θmax) in degrees covering every direction of (N, 3) scanner-frame ``xyz``.

    Rounded outward to whole multiples of ``step_v_deg`` (so rows of scans with the same step
    line up) and clamped to 0–180°; the full sphere when no point has a direction.
    """
    theta, _ = angles(xyz, GridParams(inverted=inverted))
    theta = theta[np.isfinite(theta)]
    if not len(theta):
        return 0.0, 180.0
    lo_deg, hi_deg = math.degrees(float(theta.min())), math.degrees(float(theta.max()))
    lo = max(0.0, math.floor(lo_deg / step_v_deg + 1e-9) * step_v_deg)
    hi = min(180.0, math.ceil(hi_deg / step_v_deg - 1e-9) * step_v_deg)
    if hi - lo < step_v_deg:  # every direction on one row boundary: one row
        hi = min(180.0, lo + step_v_deg)
        lo = max(0.0, hi - step_v_deg)
    return round(lo, 9), round(hi, 9)


def pixel_of(theta: np.ndarray, phi: np.ndarray, grid: GridParams) -> tuple[np.ndarray, np.ndarray]:
    """(row, col) int32 of zenith/azimuth angles (radians); both -1 where outside the grid.

    ``phi`` is the raw azimuth (as ``angles`` returns it); the grid's origin is applied here.
    ``project`` uses the same arithmetic, so its pixels are these.
    """
    th = np.ascontiguousarray(theta, dtype=np.float64).ravel()
    ph = np.ascontiguousarray(phi, dtype=np.float64).ravel()
    return _pixel_kernel(th, ph, *_grid_args(grid))


def pixel_angles(
    row: np.ndarray, col: np.ndarray, grid: GridParams
) -> tuple[np.ndarray, np.ndarray]:
    """Zenith and raw azimuth (radians, float64) of pixel centres; columns wrap modulo W."""
    _, w = grid.shape
    theta = math.radians(grid.zenith_min_deg) + (np.asarray(row) + 0.5) * math.radians(
        grid.step_v_deg
    )
    c = np.mod(np.asarray(col), w) + 0.5
    phi = np.mod(
        math.radians(grid.azimuth_origin_deg) + c * math.radians(grid.step_h_deg), 2 * np.pi
    )
    return theta, phi


def wrap_columns(col: np.ndarray, width: int) -> np.ndarray:
    """Column indices taken modulo ``width``: column -1 is W−1, column W is 0 (periodic azimuth)."""
    return np.mod(col, width)


def project(xyz: np.ndarray, grid: GridParams | None = None) -> Projection:
    """Project (N, 3) float32 scanner-frame points onto ``grid`` (default GridParams())."""
    grid = grid or GridParams()
    h, w = grid.shape
    pts = np.ascontiguousarray(xyz, dtype=np.float32).reshape(-1, 3)
    pixel, flat, range_m = _project_kernel(pts, grid.inverted, *_grid_args(grid))
    inside = flat >= 0
    density = np.bincount(flat[inside], minlength=h * w).astype(np.int32)
    winner, rank = _rank_in_pixels(flat, range_m, density)
    winner_range = np.zeros(h * w, dtype=np.float32)
    has = winner >= 0
    winner_range[has] = range_m[winner[has]]
    off = np.flatnonzero(~inside & (range_m > 0))  # NaN compares False: non-finite excluded
    theta, _ = angles(pts[off], grid) if len(off) else (np.zeros(0), None)
    above = int(np.count_nonzero(theta < math.radians(grid.zenith_min_deg)))
    return Projection(
        winner=winner.reshape(h, w),
        pixel=pixel,
        inside=inside,
        rank=rank,
        density=density.reshape(h, w),
        range_m=range_m,
        winner_range=winner_range.reshape(h, w),
        grid=grid,
        above_count=above,
        below_count=int(np.count_nonzero(theta > math.radians(grid.zenith_max_deg))),
    )


@nb.njit(cache=True)
def _rank_in_pixels(
    flat: np.ndarray, range_m: np.ndarray, density: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Counting sort of points by pixel, then by (range, index) within each pixel: O(N)."""
    n = flat.shape[0]
    npix = density.shape[0]
    start = np.zeros(npix + 1, dtype=np.int64)
    for p in range(npix):
        start[p + 1] = start[p] + density[p]
    fill = start[:-1].copy()
    order = np.empty(start[npix], dtype=np.int64)
    for i in range(n):  # ascending i keeps each pixel's points in index order
        p = flat[i]
        if p >= 0:
            order[fill[p]] = i
            fill[p] += 1
    winner = np.full(npix, -1, dtype=np.int64)
    rank = np.full(n, -1, dtype=np.int32)
    for p in range(npix):
        a, b = start[p], start[p + 1]
        if b - a > 32:
            # stable sort by range keeps the index order among equal ranges
            seg = order[a:b]
            order[a:b] = seg[np.argsort(range_m[seg], kind="mergesort")]
        else:  # the usual few points: insertion sort by (range, index), no allocation
            for u in range(a + 1, b):
                cur = order[u]
                v = u
                while v > a and range_m[order[v - 1]] > range_m[cur]:
                    order[v] = order[v - 1]
                    v -= 1
                order[v] = cur
        for k in range(a, b):
            rank[order[k]] = k - a
        if b > a:
            winner[p] = order[a]
    return winner, rank
