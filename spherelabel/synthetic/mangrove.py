"""Mangrove preset (Mangrove3D classes): mud and water, Rhizophora stems with arched prop roots,
a layered porous canopy at 4–12 m, a benchmark pipe and the instrument arm next to the scanner."""

from __future__ import annotations

import numpy as np

from .scene import Scene, SceneBuilder, bezier
from .terrain import Terrain, random_waves

GROUND, STEM, CANOPY, ROOTS, OBJECTS = 1, 2, 3, 4, 5
"""Mangrove3D class ids (0 = Void is never a point)."""
CANOPY_LAYER_M = (4.0, 12.0)
"""Canopy clusters lie entirely in this band above the mean ground."""

_TREES = 150
_PLOT_RADIUS_M = 24.0


def build(rng: np.random.Generator, scanner_height: float, stations: np.ndarray) -> Scene:
    base = -scanner_height
    terrain = Terrain(
        base=base,
        waves=random_waves(rng, 5, 0.14, (1.5, 9.0)),
        label=GROUND,
        reflectance=0.25,
        water_level=base + 0.03,
        water_label=GROUND,
        water_reflectance=0.03,
    )
    sb = SceneBuilder(terrain, rng, stations)
    for xy in sb.scatter(_TREES, _PLOT_RADIUS_M, min_spacing=2.0, clear=1.2):
        _tree(sb, xy, base)
    _objects(sb)
    return sb.build("mangrove3d", scanner_height)


def _tree(sb: SceneBuilder, xy: np.ndarray, base: float) -> None:
    """A stem (leaning for some trees), its prop roots, a few limbs and its canopy clusters."""
    rng = sb.rng
    g = float(sb.ground(xy))
    top = rng.uniform(6.0, 10.0)
    lean = rng.uniform(0.0, 0.3) if rng.random() < 0.4 else rng.uniform(0.0, 0.05)
    azimuth = rng.uniform(0, 2 * np.pi)
    tilt = np.array([np.cos(azimuth), np.sin(azimuth), 0.0]) * np.tan(lean)
    heights = np.linspace(-0.2, top, 4)
    axis = np.array([xy[0], xy[1], g]) + heights[:, None] * (np.array([0, 0, 1.0]) + tilt)
    axis[1:-1, :2] += rng.normal(0, 0.08, (2, 2))  # slightly crooked
    radius = rng.uniform(0.07, 0.18)
    sb.tubes(axis, radius * np.linspace(1.0, 0.7, 3), STEM, sb.varied(0.35))
    _prop_roots(sb, axis, radius, int(rng.integers(10, 19)))
    limbs = int(rng.integers(2, 5))
    start = axis[-2] + rng.uniform(0.3, 1.0, (limbs, 1)) * (axis[-1] - axis[-2])
    out = rng.uniform(0, 2 * np.pi, limbs)
    reach = rng.uniform(1.0, 2.5, limbs)
    rise = rng.uniform(0.5, 1.5, limbs)
    end = start + np.column_stack([reach * np.cos(out), reach * np.sin(out), rise])
    sb.capsules(start, end, rng.uniform(0.03, 0.07, limbs), STEM, sb.varied(0.35, limbs))
    lo, hi = CANOPY_LAYER_M
    clusters = int(rng.integers(4, 9))
    radii = np.column_stack(
        [
            rng.uniform(0.8, 2.0, clusters),
            rng.uniform(0.8, 2.0, clusters),
            rng.uniform(0.5, 1.0, clusters),
        ]
    )
    layer = rng.choice([5.0, 7.5, 10.0], clusters) + rng.normal(0, 0.7, clusters)
    z = base + np.clip(layer, lo + radii[:, 2], hi - radii[:, 2])
    centre = np.column_stack([axis[-1, :2] + rng.normal(0, 1.5, (clusters, 2)), z])
    sb.ellipsoids(centre, radii, CANOPY, sb.varied(0.45, clusters), rng.uniform(0.4, 1.2, clusters))


def _prop_roots(sb: SceneBuilder, axis: np.ndarray, radius: float, n: int) -> None:
    """``n`` arched prop roots from the stem ((4, 3) axis points) down to the mud, curving
    outwards first."""
    rng = sb.rng
    h = rng.uniform(0.3, 2.2, n)
    s = np.clip((h + 0.2) / (axis[-1, 2] - axis[0, 2]), 0.0, 1.0) * (len(axis) - 1)
    i = np.minimum(s.astype(int), len(axis) - 2)
    on_axis = axis[i] + (s - i)[:, None] * (axis[i + 1] - axis[i])
    angle = rng.uniform(0, 2 * np.pi, n)
    out = np.column_stack([np.cos(angle), np.sin(angle), np.zeros(n)])
    start = on_axis + out * radius * 0.8
    dist = rng.uniform(0.7, 2.0, n) * (0.5 + h / 2.2)
    foot_xy = start[:, :2] + out[:, :2] * dist[:, None]
    foot = np.column_stack([foot_xy, sb.ground(foot_xy) - 0.05])
    bend = start + out * (dist * 0.45)[:, None]
    bend[:, 2] += rng.uniform(0.1, 0.5, n)
    radii = rng.uniform(0.02, 0.045, (n, 1)) * np.linspace(1.0, 0.8, 6)
    sb.tubes(bezier(start, bend, foot, 6), radii, ROOTS, sb.varied(0.3, n))


def _objects(sb: SceneBuilder) -> None:
    """Benchmark pipe (horizontal) and the SET instrument arm on its pole beside the scanner."""
    base = float(sb.ground([1.2, -1.5]))
    sb.capsules([1.2, -1.5, base + 0.4], [3.0, -1.9, base + 0.4], 0.05, OBJECTS, 0.6)
    pole_xy = [0.0, -0.75]
    pole_ground = float(sb.ground(pole_xy))
    sb.capsules([*pole_xy, pole_ground - 0.2], [*pole_xy, -0.2], 0.03, OBJECTS, 0.5)
    sb.boxes([0.0, -0.55, -0.2], [0.03, 0.2, 0.03], 0.0, OBJECTS, 0.5)
