"""Boreal forest preset (ForestSemantic classes): spruce, pine and birch with tapered trunks,
first- and higher-order branches and porous foliage, on undulating ground with dead wood."""

from __future__ import annotations

import numpy as np

from .scene import Scene, SceneBuilder
from .terrain import Terrain, random_waves

GROUND, TRUNK, BRANCH_1, BRANCH_N, FOLIAGE, MISC = 1, 2, 3, 4, 5, 6
"""ForestSemantic class ids."""

_DETAILED_TREES, _DETAILED_RADIUS_M = 120, 24.0
_FAR_TREES, _FAR_RADIUS_M = 90, 46.0
# species: share, crown base (fraction of height), branches, elevation range (rad), reach (m)
_SPECIES = {
    "spruce": (0.45, 0.25, (18, 26), (-0.35, 0.1), (1.5, 2.8)),
    "pine": (0.35, 0.6, (10, 16), (-0.1, 0.5), (1.5, 2.5)),
    "birch": (0.2, 0.45, (10, 16), (0.3, 0.9), (2.0, 3.2)),
}


def build(rng: np.random.Generator, scanner_height: float, stations: np.ndarray) -> Scene:
    terrain = Terrain(
        base=-scanner_height,
        waves=random_waves(rng, 5, 0.25, (3.0, 20.0)),
        label=GROUND,
        reflectance=0.3,
    )
    sb = SceneBuilder(terrain, rng, stations)
    names = list(_SPECIES)
    share = np.array([_SPECIES[n][0] for n in names])
    for xy in sb.scatter(_DETAILED_TREES, _DETAILED_RADIUS_M, min_spacing=2.2, clear=2.0):
        _tree(sb, xy, names[int(rng.choice(len(names), p=share))])
    far = sb.scatter(
        _FAR_TREES, _FAR_RADIUS_M, min_spacing=3.0, clear=2.0, inner=_DETAILED_RADIUS_M + 1
    )
    for xy in far:
        _far_tree(sb, xy)
    _dead_wood(sb)
    return sb.build("forestsemantic", scanner_height)


def _directions(azimuth: np.ndarray, elevation: np.ndarray) -> np.ndarray:
    """(M, 3) unit vectors of (M,) azimuths and elevations (radians)."""
    ce = np.cos(elevation)
    return np.column_stack([np.cos(azimuth) * ce, np.sin(azimuth) * ce, np.sin(elevation)])


def _tree(sb: SceneBuilder, xy: np.ndarray, species: str) -> None:
    """Tapered trunk; first-order branches with three higher-order twigs each; foliage along
    the branches (spruce) or at their tips (pine, birch)."""
    rng = sb.rng
    _, crown_base, n_branches, elevation, reach = _SPECIES[species]
    g = float(sb.ground(xy))
    height = rng.uniform(12.0, 24.0)
    r0 = rng.uniform(0.08, 0.2) * height / 18.0
    lean = rng.normal(0, 0.03, 2)
    s = np.linspace(0.0, 1.0, 5)
    axis = np.column_stack(
        [xy[0] + lean[0] * s * height, xy[1] + lean[1] * s * height, g - 0.1 + s * height]
    )
    sb.tubes(axis, r0 * np.linspace(1.0, 0.25, 4), TRUNK, sb.varied(0.35))
    bark = float(sb.varied(0.35))
    leaves = float(sb.varied(0.5))
    n = int(rng.integers(*n_branches))
    f = rng.uniform(crown_base, 0.95, n)
    start = axis[0] + f[:, None] * (axis[-1] - axis[0])
    rel = (f - crown_base) / (1 - crown_base)
    profile = 1.0 - rel if species == "spruce" else np.sin(np.pi * np.minimum(rel + 0.15, 1.0))
    length = rng.uniform(*reach, n) * np.maximum(profile, 0.25)
    az = rng.uniform(0, 2 * np.pi, n)
    end = start + length[:, None] * _directions(az, rng.uniform(*elevation, n))
    sb.capsules(start, end, 0.02 + 0.012 * length, BRANCH_1, bark)
    k = np.repeat(np.arange(n), 3)  # three twigs per branch
    fork = start[k] + rng.uniform(0.35, 0.85, (3 * n, 1)) * (end - start)[k]
    turn = az[k] + rng.choice([-1.0, 1.0], 3 * n) * rng.uniform(0.5, 1.0, 3 * n)
    twig = rng.uniform(0.35, 0.5, 3 * n) * length[k]
    tip = fork + twig[:, None] * _directions(turn, rng.uniform(*elevation, 3 * n))
    sb.capsules(fork, tip, rng.uniform(0.01, 0.02, 3 * n), BRANCH_N, bark)
    if species == "spruce":
        centre, size = start + 0.6 * (end - start), 0.45 * length
    else:
        centre, size = end, rng.uniform(0.5, 0.9, n)
    radii = np.column_stack([size, size, np.maximum(0.35 * size, 0.25)])
    sb.ellipsoids(centre, radii, FOLIAGE, leaves, rng.uniform(1.0, 2.5, n))


def _far_tree(sb: SceneBuilder, xy: np.ndarray) -> None:
    """Trees beyond the detailed plot: a trunk and a few foliage clusters (mostly occluded)."""
    rng = sb.rng
    g = float(sb.ground(xy))
    height = rng.uniform(12.0, 24.0)
    r0 = rng.uniform(0.08, 0.2)
    base = np.array([xy[0], xy[1], g - 0.1])
    mid = base + np.array([0, 0, 0.6 * height])
    sb.tubes(np.stack([base, mid, base + [0, 0, height]]), [r0, 0.6 * r0], TRUNK, sb.varied(0.35))
    offset = np.column_stack([rng.normal(0, 1.0, (3, 2)), rng.uniform(0, 0.35 * height, 3)])
    radii = np.column_stack(
        [rng.uniform(1.0, 2.0, 3), rng.uniform(1.0, 2.0, 3), rng.uniform(0.8, 1.5, 3)]
    )
    sb.ellipsoids(mid + offset, radii, FOLIAGE, sb.varied(0.5, 3), rng.uniform(1.5, 3.0, 3))


def _dead_wood(sb: SceneBuilder) -> None:
    """Miscellany: fallen logs, stumps and boulders, one kind per site."""
    rng = sb.rng
    sites = sb.scatter(16, 20.0, min_spacing=3.0, clear=3.0)
    g = sb.ground(sites)
    kind = rng.integers(3, size=len(sites))
    n = len(sites)
    r_log = rng.uniform(0.08, 0.2, n)
    half = _directions(rng.uniform(0, 2 * np.pi, n), np.zeros(n)) * rng.uniform(1.0, 3.0, (n, 1))
    mid = np.column_stack([sites, g + 0.5 * r_log])
    log = kind == 0
    sb.capsules(
        mid[log] - half[log], mid[log] + half[log], r_log[log], MISC, sb.varied(0.3, n)[log]
    )
    stump = kind == 1
    foot = np.column_stack([sites, g - 0.1])
    tall = np.column_stack([np.zeros((n, 2)), rng.uniform(0.3, 0.7, n)])
    r_stump = rng.uniform(0.12, 0.25, n)
    sb.capsules(foot[stump], (foot + tall)[stump], r_stump[stump], MISC, sb.varied(0.3, n)[stump])
    rock = kind == 2
    radii = rng.uniform(0.3, 0.8, (n, 3))
    centre = np.column_stack([sites, g])
    sb.ellipsoids(centre[rock], radii[rock], MISC, sb.varied(0.25, n)[rock], np.inf)
