"""Urban preset (Semantic3D classes): a street between rows of buildings, with parked cars,
street lamps and a bench, street trees, bushes on grass, and pedestrians as scanning artefacts."""

from __future__ import annotations

import numpy as np

from .scene import Scene, SceneBuilder
from .terrain import Terrain, random_waves

MAN_MADE, NATURAL, HIGH_VEG, LOW_VEG, BUILDING, HARDSCAPE, ARTEFACT, CAR = 1, 2, 3, 4, 5, 6, 7, 8
"""Semantic3D class ids."""

_FRONT_Y_M = 10.0
"""Building fronts stand about this far from the street axis; grass lies beyond 9.5 m."""
_STREET_X_M = 60.0


def build(rng: np.random.Generator, scanner_height: float, stations: np.ndarray) -> Scene:
    terrain = Terrain(
        base=-scanner_height,
        waves=random_waves(rng, 4, 0.03, (5.0, 30.0)),
        label=MAN_MADE,
        reflectance=0.18,
        patches=np.array([[-1e3, 1e3, 9.5, 1e3], [-1e3, 1e3, -1e3, -9.5]]),
        patch_label=NATURAL,
        patch_reflectance=0.45,
    )
    sb = SceneBuilder(terrain, rng, stations)
    for side in (-1.0, 1.0):
        gaps = _buildings(sb, side)
        _street_furniture(sb, side)
        _cars(sb, side)
        _vegetation(sb, side, gaps)
        _pedestrians(sb, side)
    return sb.build("semantic3d", scanner_height)


def _buildings(sb: SceneBuilder, side: float) -> list[tuple[float, float]]:
    """A row of buildings along x; returns the gaps (x0, x1) between them."""
    rng = sb.rng
    x = -_STREET_X_M
    gaps = []
    while x < _STREET_X_M:
        width = rng.uniform(8.0, 20.0)
        depth = rng.uniform(10.0, 15.0)
        front = _FRONT_Y_M + rng.uniform(0.0, 1.5)
        height = rng.uniform(6.0, 25.0)
        g = float(sb.ground([x + width / 2, side * front]))
        centre = np.array([x + width / 2, side * (front + depth / 2), g - 0.2 + height / 2])
        half = np.array([width / 2, depth / 2, height / 2 + 0.2])
        sb.boxes(centre, half, rng.uniform(-0.03, 0.03), BUILDING, sb.varied(0.4, spread=0.3))
        gap = rng.uniform(0.0, 8.0) if rng.random() < 0.6 else 0.0
        if gap > 3.0:
            gaps.append((x + width, x + width + gap))
        x += width + gap
    return gaps


def _street_furniture(sb: SceneBuilder, side: float) -> None:
    """Hard scape: street lamps with arms, bollards, a bench (none next to a station)."""
    rng = sb.rng
    for x in np.arange(-45.0, 46.0, 15.0) + rng.uniform(-1.0, 1.0):
        y = side * 7.5
        if not sb.free(np.array([x, y]), 1.0):
            continue
        g = float(sb.ground([x, y]))
        foot, top = np.array([x, y, g - 0.1]), np.array([x, y, g + 6.0])
        sb.capsules(foot, top, 0.07, HARDSCAPE, 0.4)
        sb.capsules(top, top + [0, -side * 1.5, 0.2], 0.04, HARDSCAPE, 0.4)
    for x, y in zip(rng.uniform(-30.0, 30.0, 6), side * rng.uniform(6.6, 7.0, 6), strict=True):
        if not sb.free(np.array([x, y]), 1.0):
            continue
        g = float(sb.ground([x, y]))
        sb.capsules(np.array([x, y, g - 0.1]), np.array([x, y, g + 0.9]), 0.06, HARDSCAPE, 0.5)
    x = rng.uniform(-20.0, 20.0)
    g = float(sb.ground([x, side * 8.5]))
    if sb.free(np.array([x, side * 8.5]), 1.5):
        sb.boxes(
            np.array([x, side * 8.5, g + 0.45]), np.array([0.9, 0.25, 0.05]), 0.0, HARDSCAPE, 0.35
        )


def _cars(sb: SceneBuilder, side: float) -> None:
    """Parked cars (body and cabin boxes) along the kerb, at least 6 m apart."""
    rng = sb.rng
    spots = np.sort(rng.uniform(-40.0, 40.0, 10))
    spots = spots[np.concatenate([[True], np.diff(spots) >= 6.0])]
    for x in spots:
        y = side * 5.2 + rng.uniform(-0.2, 0.2)
        g = float(sb.ground([x, y]))
        yaw = rng.uniform(-0.05, 0.05) + (0.0 if rng.random() < 0.5 else np.pi)
        paint = rng.uniform(0.1, 0.8)
        if not sb.free(np.array([x, y]), 3.5):
            continue
        sb.boxes(np.array([x, y, g + 0.68]), np.array([2.2, 0.9, 0.38]), yaw, CAR, paint)
        sb.boxes(np.array([x, y, g + 1.36]), np.array([1.1, 0.8, 0.3]), yaw, CAR, 0.6 * paint)


def _vegetation(sb: SceneBuilder, side: float, gaps: list[tuple[float, float]]) -> None:
    """Street trees and trees in the gaps (high vegetation); bushes on the grass (low)."""
    rng = sb.rng
    sites = [(x, side * 8.2) for x in np.arange(-37.5, 38.0, 15.0) + rng.uniform(-1.0, 1.0)]
    sites += [((x0 + x1) / 2, side * rng.uniform(12.0, 16.0)) for x0, x1 in gaps]
    for x, y in sites:
        g = float(sb.ground([x, y]))
        h = rng.uniform(3.0, 5.0)
        crowns = [(rng.normal(0, 0.8, 2), rng.uniform(1.2, 2.5)) for _ in range(3)]
        if not sb.free(np.array([x, y]), 1.5):
            continue
        sb.capsules(np.array([x, y, g - 0.1]), np.array([x, y, g + h]), 0.15, HIGH_VEG, 0.35)
        for (ox, oy), r in crowns:
            centre = np.array([x + ox, y + oy, g + h + r * 0.6])
            sb.ellipsoids(centre, np.array([r, r, 0.8 * r]), HIGH_VEG, sb.varied(0.5), 2.0)
    for _ in range(14):
        x = rng.uniform(-45.0, 45.0)
        y = side * rng.uniform(9.6, 10.3)
        g = float(sb.ground([x, y]))
        radii = np.array([rng.uniform(0.6, 1.4), rng.uniform(0.4, 0.8), rng.uniform(0.4, 0.8)])
        if not sb.free(np.array([x, y]), 1.5 + radii[0]):
            continue
        sb.ellipsoids(np.array([x, y, g + 0.7 * radii[2]]), radii, LOW_VEG, sb.varied(0.45), 4.0)


def _pedestrians(sb: SceneBuilder, side: float) -> None:
    """People walking during the scan: solid blobs labelled as scanning artefacts."""
    rng = sb.rng
    for x in rng.uniform(-25.0, 25.0, 4):
        y = side * rng.uniform(6.5, 9.0)
        g = float(sb.ground([x, y]))
        radii = np.array([rng.uniform(0.2, 0.6), 0.2, 0.85])
        if not sb.free(np.array([x, y]), 1.5):
            continue
        sb.ellipsoids(np.array([x, y, g + 0.85]), radii, ARTEFACT, 0.3, extinction=np.inf)
