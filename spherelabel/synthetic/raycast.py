"""The synthetic scanner: first hit per beam, then intensity, detection and range noise.

Casting keeps, per beam, the nearest range and which primitive gave it; the terrain is cast over
all beams at once, primitives over the (beam, primitive) pairs of their angular blocks in chunks of
``max_pairs`` (memory stays bounded). Pairs whose bounding sphere is missed or lies behind the
nearest hit so far are dropped before the exact test; a scatter-min (``np.minimum.at``) per
chunk keeps the nearest hit.

Returns follow a simple radiometric model: ``I = ρ·|cos α| / (1 + (r / r_ref)²)`` for reflectance
ρ, incidence angle α and range r, times 5 % speckle. Returns weaker than the detection threshold
(grazing ground far away, water) are lost, and a few more drop at random.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..progress import ProgressFn, no_progress
from .primitives import MISS, sphere_span
from .raygrid import RayGrid
from .scene import Scene

TERRAIN = -1
"""``Hits.kind`` of a beam that ended on the terrain."""
NO_HIT = -2
"""``Hits.kind`` of a beam that hit nothing within range."""
REFERENCE_RANGE_M = 10.0
"""r_ref of the intensity model: the range at which the 1/r² fall-off halves the return."""


@dataclass
class Hits:
    """First hit of every beam. All arrays are (H·W,), row-major over the beam grid.

    range_m: float64, ``inf`` where no hit; kind: int8, index of the scene's primitive set,
    ``TERRAIN`` or ``NO_HIT``; index: int64 primitive within its set, -1 for terrain / no hit.
    """

    range_m: np.ndarray
    kind: np.ndarray
    index: np.ndarray


@dataclass
class Returns:
    """The detected returns (M points) and their beam-grid origin.

    xyz: (M, 3) float64 points in the scene frame (scanner at the origin), range noise included;
    beam: (M,) int64 flat beam index; labels: (M,) uint8; intensity: (M,) float32 in [0, 1];
    lost_weak / lost_random: beams whose hit was too weak / randomly dropped.
    """

    xyz: np.ndarray
    beam: np.ndarray
    labels: np.ndarray
    intensity: np.ndarray
    lost_weak: int
    lost_random: int


def cast(
    scene: Scene,
    grid: RayGrid,
    dirs: np.ndarray,
    *,
    max_range: float,
    max_pairs: int,
    rng: np.random.Generator,
    progress: ProgressFn = no_progress,
) -> Hits:
    """First hit along each beam direction ``dirs`` ((H·W, 3) float64 unit, scene frame)."""
    n = len(dirs)
    best = np.minimum(scene.terrain.intersect(dirs, max_range), max_range)
    kind = np.where(best < max_range, TERRAIN, NO_HIT).astype(np.int8)
    index = np.full(n, -1, dtype=np.int64)
    progress(0.2, "terrain")
    sets = scene.primitive_sets()
    for s, prims in enumerate(sets):
        if not len(prims):
            continue
        lo, hi = prims.bounds()
        centre, radius = prims.spheres()
        power = np.einsum("ij,ij->i", centre, centre) - radius**2
        for k, beam in grid.pairs(grid.blocks(lo, hi, max_range), max_pairs):
            d = dirs[beam]
            near, far = sphere_span(d, centre[k], power[k])
            maybe = (near < best[beam]) & (far > 0)  # NaN (sphere missed) compares False
            beam, k, d = beam[maybe], k[maybe], d[maybe]
            t = prims.intersect(d, k, rng)
            closer = t < best[beam]
            beam, k, t = beam[closer], k[closer], t[closer]
            np.minimum.at(best, beam, t)
            won = t == best[beam]
            kind[beam[won]] = s
            index[beam[won]] = k[won]
        progress(0.2 + 0.7 * (s + 1) / len(sets), f"{type(prims).__name__.lower()}")
    best[kind == NO_HIT] = MISS
    return Hits(range_m=best, kind=kind, index=index)


def detect(
    scene: Scene,
    hits: Hits,
    dirs: np.ndarray,
    *,
    min_range: float,
    threshold: float,
    dropout: float,
    range_noise: float,
    rng: np.random.Generator,
) -> Returns:
    """Turn first hits into returns: normals, intensity, detection, labels, noisy points."""
    beam = np.flatnonzero(hits.kind != NO_HIT)
    beam = beam[hits.range_m[beam] >= min_range]
    d = dirs[beam]
    r = hits.range_m[beam]
    p = d * r[:, None]
    kind = hits.kind[beam]
    normal = np.zeros_like(p)
    labels = np.zeros(len(beam), dtype=np.uint8)
    refl = np.zeros(len(beam), dtype=np.float32)
    on_terrain = kind == TERRAIN
    normal[on_terrain] = scene.terrain.normals(p[on_terrain])
    labels[on_terrain], refl[on_terrain] = scene.terrain.label_and_reflectance(p[on_terrain])
    for s, prims in enumerate(scene.primitive_sets()):
        mine = np.flatnonzero(kind == s)
        k = hits.index[beam[mine]]
        normal[mine] = prims.normals(p[mine], k, rng)
        labels[mine] = prims.label[k]
        refl[mine] = prims.reflectance[k]
    cos_inc = np.abs(np.einsum("ij,ij->i", normal, d))
    speckle = 1.0 + 0.05 * rng.standard_normal(len(beam))
    intensity = refl * cos_inc / (1.0 + (r / REFERENCE_RANGE_M) ** 2) * speckle
    strong = intensity >= threshold
    kept = strong & (rng.random(len(beam)) >= dropout)
    noisy = r[kept] + range_noise * rng.standard_normal(int(kept.sum()))
    return Returns(
        xyz=d[kept] * noisy[:, None],
        beam=beam[kept],
        labels=labels[kept],
        intensity=np.clip(intensity[kept], 0.0, 1.0).astype(np.float32),
        lost_weak=int((~strong).sum()),
        lost_random=int((strong & ~kept).sum()),
    )
