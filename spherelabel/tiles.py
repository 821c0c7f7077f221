"""Azimuth × elevation tiles of a scan, each padded with the points its neighbourhoods need.

Tiles bound the memory of the feature computation by the tile instead of the scan. Sector and band
limits are point-count quantiles, so tiles are balanced. The padding ("halo") of a tile is every
point that may lie within ``margin`` metres of one of its points; it is selected by angle:

- a point at range ρ ≤ margin may neighbour any direction (its ball holds the scanner): kept;
- otherwise a ball of radius ``margin`` around it subtends the half-angle m = asin(margin / ρ), so
  a neighbour of the tile must be within m of the tile's zenith band, and, at azimuth distance
  δφ from the tile's sector, sin θ · sin(min(δφ, π/2)) ≤ sin m (the distance to a meridian).

Both tests are necessary conditions, so the halo is a superset and the tiled result is exact.
The azimuth is periodic: the sector distance is taken around the circle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np

from .kernel_cache import ensure_fresh

ensure_fresh()  # before a kernel is loaded from numba's cache (kernel_cache)


@dataclass
class Tile:
    """One tile: ``core`` (its own points) and ``halo`` (neighbours only), int64 indices."""

    core: np.ndarray
    halo: np.ndarray
    zenith: tuple[float, float]
    azimuth: tuple[float, float]

    @property
    def size(self) -> int:
        return len(self.core) + len(self.halo)


@nb.njit(cache=True, parallel=True)
def _spherical(xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    n = xyz.shape[0]
    rho = np.empty(n, dtype=np.float64)
    theta = np.empty(n, dtype=np.float64)
    phi = np.empty(n, dtype=np.float64)
    for i in nb.prange(n):
        x, y, z = np.float64(xyz[i, 0]), np.float64(xyz[i, 1]), np.float64(xyz[i, 2])
        r = math.sqrt(x * x + y * y + z * z)
        rho[i] = r
        theta[i] = math.acos(min(max(z / r, -1.0), 1.0)) if r > 0 else 0.0
        a = math.atan2(y, x)
        phi[i] = a + 2 * math.pi if a < 0 else a
    return rho, theta, phi


def _quantile_edges(values: np.ndarray, parts: int, lo: float, hi: float) -> np.ndarray:
    """``parts + 1`` edges in [lo, hi] splitting ``values`` into parts of similar counts."""
    hist, edges = np.histogram(values, bins=4096, range=(lo, hi))
    cum = np.cumsum(hist)
    targets = cum[-1] * np.arange(1, parts) / parts
    cut = edges[1:][np.searchsorted(cum, targets)]
    return np.concatenate([[lo], cut, [hi]])


@nb.njit(cache=True, parallel=True)
def _halo_mask(
    rho: np.ndarray,
    theta: np.ndarray,
    phi: np.ndarray,
    core: np.ndarray,
    z0: float,
    z1: float,
    a0: float,
    a1: float,
    margin: float,
) -> np.ndarray:
    n = rho.shape[0]
    keep = np.zeros(n, dtype=np.bool_)
    width = a1 - a0
    for i in nb.prange(n):
        if core[i]:
            continue
        r = rho[i]
        if r <= margin:
            keep[i] = True
            continue
        sin_m = margin / r
        m = math.asin(sin_m)
        dz = max(z0 - theta[i], theta[i] - z1, 0.0)
        if dz > m:
            continue
        # periodic distance from phi to the arc [a0, a0 + width]
        rel = (phi[i] - a0) % (2 * math.pi)
        dphi = 0.0 if rel <= width else min(rel - width, 2 * math.pi - rel)
        if math.sin(theta[i]) * math.sin(min(dphi, math.pi / 2)) <= sin_m:
            keep[i] = True
    return keep


def plan_tiles(xyz: np.ndarray, *, max_points: int, margin: float) -> list[Tile]:
    """Split (N, 3) scanner-frame points into balanced tiles of ≤ ~max_points core points.

    One tile (no halo) when N <= max_points. Zenith bands are added once there are ≥ 4 tiles.
    """
    n = len(xyz)
    if n <= max_points:
        return [
            Tile(
                np.arange(n, dtype=np.int64), np.empty(0, np.int64), (0, math.pi), (0, 2 * math.pi)
            )
        ]
    rho, theta, phi = _spherical(np.ascontiguousarray(xyz, dtype=np.float32))
    n_tiles = -(-n // max_points)
    n_el = 1 if n_tiles < 4 else 2
    n_az = -(-n_tiles // n_el)
    az_edges = _quantile_edges(phi, n_az, 0.0, 2 * math.pi)
    sector = np.clip(np.searchsorted(az_edges, phi, side="right") - 1, 0, n_az - 1)
    tiles = []
    for s in range(n_az):
        in_sector = np.flatnonzero(sector == s)
        z_edges = _quantile_edges(theta[in_sector], n_el, 0.0, math.pi)
        band = np.clip(np.searchsorted(z_edges, theta[in_sector], side="right") - 1, 0, n_el - 1)
        for b in range(n_el):
            core = in_sector[band == b]
            if len(core) == 0:
                continue
            is_core = np.zeros(n, dtype=np.bool_)
            is_core[core] = True
            z0, z1 = float(z_edges[b]), float(z_edges[b + 1])
            a0, a1 = float(az_edges[s]), float(az_edges[s + 1])
            halo = np.flatnonzero(_halo_mask(rho, theta, phi, is_core, z0, z1, a0, a1, margin))
            tiles.append(Tile(core, halo, (z0, z1), (a0, a1)))
    return tiles
