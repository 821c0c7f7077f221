"""Virtual spheres (paper, Stage 3 and supplement S3): a 2D layer re-projected onto a uniform
spherical grid of chosen angular step and radius.

The grid is equiangular: cell centres every ``step_deg`` in zenith over [zenith_min, zenith_max]
and in azimuth over 360°, so the number of grid points follows from the step and the zenith range
alone — ceil((θmax − θmin) / Δ) × round(360 / Δ), 135 × 360 = 48 600 at 1° over 45–180° (the
paper's "~48 K" for an 800 K-point scan) — never from the scan's density. Each grid point takes
the value of the layer's pixel at its angles; grid points over void pixels (no return) are dropped.

Any (H, W[, C]) layer on the scan's grid works: a rendered map or stack (RGB), a label mask
through a palette, an uncertainty map through a colormap (``spherelabel.render`` makes those).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from .errors import ConfigError
from .projection import GridParams, pixel_of


class SphereParams(BaseModel):
    """The virtual sphere's grid (copied next to every exported sphere)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    step_deg: float = Field(
        default=1.0, gt=0, le=90, description="angular step in zenith and azimuth"
    )
    radius_m: float = Field(default=1.0, gt=0, description="sphere radius (m)")
    zenith_min_deg: float = Field(default=45.0, ge=0, lt=180)
    zenith_max_deg: float = Field(default=180.0, gt=0, le=180)

    @model_validator(mode="after")
    def _check(self) -> SphereParams:
        if self.zenith_max_deg <= self.zenith_min_deg:
            raise ValueError("zenith_max_deg must be larger than zenith_min_deg")
        return self

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, cols) of the sphere grid: zenith cells × azimuth cells."""
        rows = max(1, math.ceil((self.zenith_max_deg - self.zenith_min_deg) / self.step_deg - 1e-9))
        return rows, max(1, math.ceil(360.0 / self.step_deg - 1e-9))

    @property
    def count(self) -> int:
        """Grid points before void pixels are dropped."""
        rows, cols = self.shape
        return rows * cols


def sphere_angles(params: SphereParams) -> tuple[np.ndarray, np.ndarray]:
    """Zenith and azimuth (radians, float64, each (M,)) of the grid's cell centres, row-major.

    The last zenith row is centred inside [θmin, θmax] even when the step does not divide it.
    """
    rows, cols = params.shape
    step = math.radians(params.step_deg)
    t0, t1 = math.radians(params.zenith_min_deg), math.radians(params.zenith_max_deg)
    theta = np.minimum(t0 + (np.arange(rows) + 0.5) * step, t1)
    phi = (np.arange(cols) + 0.5) * (2 * math.pi / cols)
    tt, pp = np.meshgrid(theta, phi, indexing="ij")
    return tt.reshape(-1), pp.reshape(-1)


@dataclass
class VirtualSphere:
    """A coloured virtual sphere.

    Attributes:
        xyz: (M, 3) float32 points on the sphere, scanner frame (centred on the scanner).
        colors: (M, C) layer values of the kept grid points (uint8 RGB for rendered layers).
        pixel: (M, 2) int32 (row, col) of the layer pixel each point was sampled from.
        grid_points: grid points before dropping void pixels (``params.count``).
        params: the sphere's grid.
    """

    xyz: np.ndarray
    colors: np.ndarray
    pixel: np.ndarray
    grid_points: int
    params: SphereParams

    def __len__(self) -> int:
        return len(self.xyz)

    def summary(self, scan_points: int) -> dict[str, float | int]:
        """Point counts and the scan-to-sphere size ratio (what the CLI and the viewer report)."""
        return {
            "step_deg": self.params.step_deg,
            "grid_points": self.grid_points,
            "sphere_points": len(self),
            "scan_points": scan_points,
            "size_ratio": scan_points / max(len(self), 1),
        }


def virtual_sphere(
    layer: np.ndarray,
    valid: np.ndarray,
    grid: GridParams,
    params: SphereParams | None = None,
) -> VirtualSphere:
    """Sample an (H, W[, C]) layer on ``grid`` at the sphere's grid points.

    Args:
        layer: (H, W) or (H, W, C) values on the scan's grid (e.g. (H, W, 3) uint8 RGB).
        valid: (H, W) bool, False for void pixels (no return): those grid points are dropped.
        grid: the scan's spherical grid.
        params: the sphere's grid; default SphereParams().
    """
    params = params or SphereParams()
    layer = np.asarray(layer)
    if layer.shape[:2] != grid.shape or np.shape(valid) != grid.shape:
        raise ConfigError(
            f"layer {layer.shape[:2]} / valid {np.shape(valid)} do not match the grid {grid.shape}"
        )
    theta, phi = sphere_angles(params)
    # the grid's zenith is measured from its own axis (−z when inverted); so is the sphere's
    row, col = pixel_of(theta, phi, grid)
    keep = row >= 0
    keep[keep] = np.asarray(valid)[row[keep], col[keep]]
    row, col, theta, phi = row[keep], col[keep], theta[keep], phi[keep]
    sin_t = np.sin(theta)
    up = -1.0 if grid.inverted else 1.0
    xyz = params.radius_m * np.stack(
        [sin_t * np.cos(phi), sin_t * np.sin(phi), up * np.cos(theta)], axis=1
    )
    values = layer[row, col]
    colors = values.reshape(len(values), -1) if values.ndim == 1 else values
    return VirtualSphere(
        xyz=xyz.astype(np.float32),
        colors=colors,
        pixel=np.stack([row, col], axis=1).astype(np.int32),
        grid_points=params.count,
        params=params,
    )


def write_sphere_ply(sphere: VirtualSphere, path: str | Path) -> Path:
    """Write a sphere with uint8 RGB colours as binary PLY (x, y, z, red, green, blue)."""
    from plyfile import PlyData, PlyElement

    if sphere.colors.dtype != np.uint8 or sphere.colors.shape[1:] != (3,):
        raise ConfigError("a sphere PLY needs (M, 3) uint8 colours; render the layer first")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    vertex = np.empty(
        len(sphere),
        dtype=[
            ("x", "f4"),
            ("y", "f4"),
            ("z", "f4"),
            ("red", "u1"),
            ("green", "u1"),
            ("blue", "u1"),
        ],
    )
    for i, axis in enumerate("xyz"):
        vertex[axis] = sphere.xyz[:, i]
    for i, channel in enumerate(("red", "green", "blue")):
        vertex[channel] = sphere.colors[:, i]
    comments = [f"spherelabel virtual sphere {sphere.params.model_dump_json()}"]
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    PlyData([PlyElement.describe(vertex, "vertex")], text=False, comments=comments).write(str(tmp))
    os.replace(tmp, path)
    return path
