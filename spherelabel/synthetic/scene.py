"""A synthetic scene: terrain plus primitive sets, and the builder the presets fill.

Scene frame: metres, z up, the scanner at the origin, the terrain ``scanner_height`` below it.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from .primitives import Boxes, Capsules, Ellipsoids, Primitives
from .terrain import Terrain


@dataclass
class Scene:
    """Everything the scanner can hit, with the class schema its labels belong to."""

    terrain: Terrain
    capsules: Capsules
    ellipsoids: Ellipsoids
    boxes: Boxes
    schema: str
    scanner_height: float

    def primitive_sets(self) -> list[Primitives]:
        """The primitive sets in a fixed order (their position is ``Hits.kind``)."""
        return [self.capsules, self.ellipsoids, self.boxes]

    @property
    def primitive_count(self) -> int:
        return sum(len(s) for s in self.primitive_sets())

    def shifted(self, dx: float, dy: float) -> Scene:
        """The scene seen from a scanner standing at (dx, dy): everything moved by (-dx, -dy)."""
        move = np.array([dx, dy, 0.0])
        c, e, b = self.capsules, self.ellipsoids, self.boxes
        return replace(
            self,
            terrain=self.terrain.shifted(dx, dy),
            capsules=replace(c, a=c.a - move, b=c.b - move),
            ellipsoids=replace(e, centre=e.centre - move),
            boxes=replace(b, centre=b.centre - move),
        )


def _column(value: ArrayLike, m: int, width: int = 0) -> np.ndarray:
    """``value`` broadcast to (m,) or (m, width) float64."""
    shape = (m, width) if width else (m,)
    return np.broadcast_to(np.asarray(value, dtype=np.float64), shape)


def _stack(blocks: list[np.ndarray], width: int) -> np.ndarray:
    return np.concatenate(blocks) if blocks else np.zeros((0, width))


@dataclass
class SceneBuilder:
    """Collects primitives in array blocks; presets place whole groups (all roots of a tree,
    all branches) per call, so layout stays cheap next to ray casting."""

    terrain: Terrain
    rng: np.random.Generator
    stations: np.ndarray
    """(S, 2) scanner positions (xy) that trees and objects keep clear of."""
    cap_rows: list[np.ndarray] = field(default_factory=list)
    ellipsoid_rows: list[np.ndarray] = field(default_factory=list)
    box_rows: list[np.ndarray] = field(default_factory=list)

    def free(self, xy: np.ndarray, clear: float) -> bool:
        """Whether (x, y) is at least ``clear`` from every scanner station."""
        return bool(np.all(np.hypot(*(self.stations - xy).T) >= clear))

    def scatter(
        self, count: int, radius: float, *, min_spacing: float, clear: float, inner: float = 0.0
    ) -> np.ndarray:
        """(≤ count, 2) xy positions in the annulus ``inner``–``radius`` around the scene origin,
        ``min_spacing`` apart and ``clear`` from every station.

        Dart throwing over a fixed candidate list, so the result depends on the seed only.
        """
        candidates = self.rng.uniform(-radius, radius, (count * 8, 2))
        dist = np.hypot(candidates[:, 0], candidates[:, 1])
        gap = np.min(
            np.hypot(*(candidates[:, None, :] - self.stations[None, :, :]).transpose(2, 0, 1)),
            axis=1,
        )
        candidates = candidates[(dist <= radius) & (dist >= inner) & (gap >= clear)]
        kept = np.empty((count, 2))
        n = 0
        for p in candidates:
            if n == count:
                break
            if n == 0 or np.min(np.sum((kept[:n] - p) ** 2, axis=1)) >= min_spacing**2:
                kept[n] = p
                n += 1
        return kept[:n]

    def ground(self, xy: ArrayLike) -> np.ndarray:
        """Ground height (water ignored) below (M, 2) or (2,) positions: (M,) or ()."""
        p = np.asarray(xy, dtype=np.float64)
        return self.terrain.ground(p[..., 0], p[..., 1])

    def capsules(
        self, a: ArrayLike, b: ArrayLike, radius: ArrayLike, label: int, refl: ArrayLike
    ) -> None:
        """Capsules a–b ((M, 3) or (3,) each); radius and reflectance scalars or (M,)."""
        a2, b2 = np.atleast_2d(a), np.atleast_2d(b)
        m = max(len(a2), len(b2))
        cols = [_column(a2, m, 3), _column(b2, m, 3), _column(radius, m)]
        self.cap_rows.append(np.column_stack([*cols, _column(label, m), _column(refl, m)]))

    def tubes(self, points: np.ndarray, radii: ArrayLike, label: int, refl: ArrayLike) -> None:
        """Curved tubes through (M, n + 1, 3) points (capsule chains); radii (M, n) or (n,)
        per segment, reflectance scalar or (M,)."""
        p = points.reshape(-1, points.shape[-2], 3)
        m, n = len(p), p.shape[1] - 1
        r = np.broadcast_to(np.asarray(radii, dtype=np.float64), (m, n)).ravel()
        refl_rows = np.repeat(_column(refl, m), n)
        self.capsules(p[:, :-1].reshape(-1, 3), p[:, 1:].reshape(-1, 3), r, label, refl_rows)

    def ellipsoids(
        self,
        centre: ArrayLike,
        radii: ArrayLike,
        label: int,
        refl: ArrayLike,
        extinction: ArrayLike,
    ) -> None:
        """Ellipsoids ((M, 3) centres and radii); ``extinction`` (1/m) inf for solid ones,
        finite for porous leaf clusters."""
        c = np.atleast_2d(centre)
        m = len(c)
        cols = [_column(c, m, 3), _column(radii, m, 3), _column(extinction, m)]
        self.ellipsoid_rows.append(np.column_stack([*cols, _column(label, m), _column(refl, m)]))

    def boxes(
        self, centre: ArrayLike, half: ArrayLike, yaw: ArrayLike, label: int, refl: ArrayLike
    ) -> None:
        """Boxes ((M, 3) centres and half extents) turned by ``yaw`` about the vertical."""
        c = np.atleast_2d(centre)
        m = len(c)
        cols = [_column(c, m, 3), _column(half, m, 3), _column(yaw, m)]
        self.box_rows.append(np.column_stack([*cols, _column(label, m), _column(refl, m)]))

    def varied(self, reflectance: float, size: int | None = None, spread: float = 0.15) -> Any:
        """Reflectance(s) varied by ±``spread`` (relative) between objects of one class."""
        factor = 1 + self.rng.uniform(-spread, spread, size)
        return np.clip(reflectance * factor, 0.01, 1.0)

    def build(self, schema: str, scanner_height: float) -> Scene:
        c, e, b = _stack(self.cap_rows, 9), _stack(self.ellipsoid_rows, 9), _stack(self.box_rows, 9)
        return Scene(
            terrain=self.terrain,
            capsules=Capsules(
                a=c[:, 0:3].copy(),
                b=c[:, 3:6].copy(),
                radius=c[:, 6].copy(),
                label=c[:, 7].astype(np.uint8),
                reflectance=c[:, 8].astype(np.float32),
            ),
            ellipsoids=Ellipsoids(
                centre=e[:, 0:3].copy(),
                radii=e[:, 3:6].copy(),
                extinction=e[:, 6].copy(),
                label=e[:, 7].astype(np.uint8),
                reflectance=e[:, 8].astype(np.float32),
            ),
            boxes=Boxes(
                centre=b[:, 0:3].copy(),
                half=b[:, 3:6].copy(),
                yaw=b[:, 6].copy(),
                label=b[:, 7].astype(np.uint8),
                reflectance=b[:, 8].astype(np.float32),
            ),
            schema=schema,
            scanner_height=scanner_height,
        )


def bezier(p0: np.ndarray, p1: np.ndarray, p2: np.ndarray, n: int) -> np.ndarray:
    """(M, n + 1, 3) points of quadratic Bézier curves p0 → p2 pulled towards p1 ((M, 3) each)."""
    s = np.linspace(0.0, 1.0, n + 1)[None, :, None]
    p0, p1, p2 = (np.atleast_2d(p)[:, None, :] for p in (p0, p1, p2))
    return (1 - s) ** 2 * p0 + 2 * (1 - s) * s * p1 + s**2 * p2
