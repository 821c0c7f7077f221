"""Ray–primitive intersection for the synthetic scanner: capsules, ellipsoids and boxes.

Every ray starts at the scanner (the origin of the scene frame), so the intersection formulas
drop the ray origin. A primitive *set* stores its parameters as arrays (structure of arrays) and
intersects (ray, primitive) *pairs*: ``intersect(dirs, k)`` takes (P, 3) float64 unit directions
and (P,) int64 primitive indices and returns (P,) float64 ranges, ``inf`` where the ray misses.
Normals are computed afterwards, only for the rays a primitive won.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

MISS = np.inf
"""Range of a ray that does not hit a primitive."""


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.einsum("ij,ij->i", a, b)


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=1, keepdims=True)
    return v / np.where(n > 0, n, 1.0)


def sphere_span(
    d: np.ndarray, centre: np.ndarray, power: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Entry and exit ranges of rays from the origin through spheres; NaN where they miss.

    d, centre: (P, 3); power: (P,) |centre|² − radius² (precomputed per sphere).
    """
    b = _dot(d, centre)
    with np.errstate(invalid="ignore"):
        root = np.sqrt(b * b - power)
    return b - root, b + root


def _sphere_entry(d: np.ndarray, centre: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Entry range of rays from the origin into spheres (centre (P,3), radius (P,)); inf on miss."""
    b = _dot(d, centre)
    h = b * b - (_dot(centre, centre) - r * r)
    with np.errstate(invalid="ignore"):
        t = b - np.sqrt(h)
    return np.where((h >= 0) & (t > 0), t, MISS)


@dataclass
class PrimitiveSet:
    """Common part of a primitive set: per-primitive class label and reflectance (0–1, 905 nm).

    Every set also gives ``bounds()`` (axis-aligned boxes, for the angular blocks) and
    ``spheres()`` (bounding spheres, for the cheap per-pair cull before the exact test).
    """

    label: np.ndarray = field(default_factory=lambda: np.zeros(0, np.uint8))
    reflectance: np.ndarray = field(default_factory=lambda: np.zeros(0, np.float32))

    def __len__(self) -> int:
        return len(self.label)


@dataclass
class Capsules(PrimitiveSet):
    """Sphere-swept segments a–b of radius r: stems, roots, branches, poles, pipes.

    Chains of capsules make curved tubes without gaps at the joints.
    a, b: (K, 3) float64 end points; radius: (K,) float64.
    """

    a: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    b: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    radius: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        r = self.radius[:, None]
        return np.minimum(self.a, self.b) - r, np.maximum(self.a, self.b) + r

    def spheres(self) -> tuple[np.ndarray, np.ndarray]:
        half = 0.5 * np.linalg.norm(self.b - self.a, axis=1)
        return 0.5 * (self.a + self.b), half + self.radius

    def intersect(self, d: np.ndarray, k: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        pa, pb, r = self.a[k], self.b[k], self.radius[k]
        ba = pb - pa
        oa = -pa
        baba = _dot(ba, ba)
        bard = _dot(ba, d)
        baoa = _dot(ba, oa)
        a = baba - bard * bard
        b = baba * _dot(d, oa) - baoa * bard
        c = baba * _dot(oa, oa) - baoa * baoa - r * r * baba
        h = b * b - a * c
        with np.errstate(invalid="ignore", divide="ignore"):
            t_body = (-b - np.sqrt(h)) / a
        y = baoa + t_body * bard
        body = (h >= 0) & (a > 1e-12) & (y > 0) & (y < baba) & (t_body > 0)
        # The first hit of the union is the smallest entry over body and both end spheres.
        t = np.minimum(_sphere_entry(d, pa, r), _sphere_entry(d, pb, r))
        return np.where(body, np.minimum(t_body, t), t)

    def normals(self, p: np.ndarray, k: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        pa, ba = self.a[k], self.b[k] - self.a[k]
        s = np.clip(_dot(p - pa, ba) / np.maximum(_dot(ba, ba), 1e-12), 0.0, 1.0)
        return _unit(p - (pa + s[:, None] * ba))


@dataclass
class Ellipsoids(PrimitiveSet):
    """Axis-aligned ellipsoids; with a finite ``extinction`` (1/m) they are porous leaf clusters.

    A porous ellipsoid stops a ray at an exponentially distributed depth inside it (Beer–Lambert,
    mean free path 1/extinction) or lets it through, so canopies are volumes with gaps, not shells,
    and their normals are random leaf orientations. ``extinction = inf`` is a solid surface.
    centre, radii: (K, 3) float64; extinction: (K,) float64.
    """

    centre: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    radii: np.ndarray = field(default_factory=lambda: np.ones((0, 3)))
    extinction: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self.centre - self.radii, self.centre + self.radii

    def spheres(self) -> tuple[np.ndarray, np.ndarray]:
        return self.centre, self.radii.max(axis=1)

    def intersect(self, d: np.ndarray, k: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        inv = 1.0 / self.radii[k]
        o = -self.centre[k] * inv
        dd = d * inv
        a = _dot(dd, dd)
        b = _dot(o, dd)
        h = b * b - a * (_dot(o, o) - 1.0)
        with np.errstate(invalid="ignore"):
            root = np.sqrt(h)
        t0, t1 = (-b - root) / a, (-b + root) / a
        ext = self.extinction[k]
        with np.errstate(divide="ignore"):
            depth = rng.exponential(1.0, len(k)) / ext
        t = np.maximum(t0, 0.0) + np.where(np.isinf(ext), 0.0, depth)
        return np.where((h >= 0) & (t1 > 0) & (t < t1), t, MISS)

    def normals(self, p: np.ndarray, k: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        solid = _unit((p - self.centre[k]) / self.radii[k] ** 2)
        leaves = _unit(rng.normal(size=p.shape))
        return np.where(np.isinf(self.extinction[k])[:, None], solid, leaves)


@dataclass
class Boxes(PrimitiveSet):
    """Boxes turned by ``yaw`` (radians) about the vertical: buildings, cars, instrument arms.

    centre, half: (K, 3) float64 centre and half extents; yaw: (K,) float64.
    """

    centre: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    half: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    yaw: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        c, s = np.abs(np.cos(self.yaw)), np.abs(np.sin(self.yaw))
        hx, hy, hz = self.half.T
        ext = np.stack([c * hx + s * hy, s * hx + c * hy, hz], axis=1)
        return self.centre - ext, self.centre + ext

    def spheres(self) -> tuple[np.ndarray, np.ndarray]:
        return self.centre, np.linalg.norm(self.half, axis=1)

    def _local(self, v: np.ndarray, k: np.ndarray) -> np.ndarray:
        """World vectors (P, 3) turned into the boxes' own axes."""
        c, s = np.cos(self.yaw[k]), np.sin(self.yaw[k])
        return np.stack([c * v[:, 0] + s * v[:, 1], -s * v[:, 0] + c * v[:, 1], v[:, 2]], axis=1)

    def intersect(self, d: np.ndarray, k: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        o = self._local(-self.centre[k], k)
        dl = self._local(d, k)
        h = self.half[k]
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / dl
            t1, t2 = (-h - o) * inv, (h - o) * inv
        t_near = np.nanmax(np.minimum(t1, t2), axis=1)
        t_far = np.nanmin(np.maximum(t1, t2), axis=1)
        return np.where((t_near <= t_far) & (t_near > 0), t_near, MISS)

    def normals(self, p: np.ndarray, k: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        q = self._local(p - self.centre[k], k) / self.half[k]
        axis = np.argmax(np.abs(q), axis=1)
        n_local = np.zeros_like(q)
        rows = np.arange(len(q))
        n_local[rows, axis] = np.sign(q[rows, axis])
        c, s = np.cos(self.yaw[k]), np.sin(self.yaw[k])
        x, y = n_local[:, 0], n_local[:, 1]
        return np.stack([c * x - s * y, s * x + c * y, n_local[:, 2]], axis=1)


Primitives = Capsules | Ellipsoids | Boxes
