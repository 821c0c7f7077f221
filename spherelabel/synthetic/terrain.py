"""The ground of a synthetic scene: a height field with micro-relief, optional flat water, patches.

The height is ``base + Σ amplitude·sin(kx·x + ky·y + phase)``. A water level turns every place where
the ground lies below it into a flat water surface (the surface is max(ground, water)).
Rectangular patches give another class and reflectance (natural terrain beside a street).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from .primitives import MISS

_MAX_ITERATIONS = 40
_TOLERANCE_M = 2e-4


@dataclass
class Terrain:
    """Height field z = h(x, y) below the scanner.

    Attributes:
        base: mean ground height (m) in the scene frame; the scanner is at z = 0.
        waves: (M, 4) float64 rows (kx, ky, phase, amplitude) of the micro-relief.
        label / reflectance: class id and 905 nm reflectance of bare ground.
        water_level: height of a flat water surface, or None.
        water_label / water_reflectance: class and reflectance of water.
        patches: (Q, 4) float64 rectangles (x0, x1, y0, y1) labelled ``patch_label``.
    """

    base: float
    waves: np.ndarray
    label: int
    reflectance: float
    water_level: float | None = None
    water_label: int = 0
    water_reflectance: float = 0.05
    patches: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    patch_label: int = 0
    patch_reflectance: float = 0.0

    @property
    def relief(self) -> float:
        """Largest deviation of the ground from ``base`` (m)."""
        return float(np.abs(self.waves[:, 3]).sum())

    def shifted(self, dx: float, dy: float) -> Terrain:
        """The same terrain in a frame whose origin is at (dx, dy)."""
        waves = self.waves.copy()
        waves[:, 2] += waves[:, 0] * dx + waves[:, 1] * dy
        patches = self.patches - np.array([dx, dx, dy, dy])
        return replace(self, waves=waves, patches=patches)

    def ground(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Ground height (without water) at (x, y), same shape as x."""
        z = np.full(np.shape(x), self.base)
        for kx, ky, phase, amp in self.waves:
            z += amp * np.sin(kx * x + ky * y + phase)
        return z

    def surface(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Height the laser sees: the ground, or the water where the ground is below it."""
        z = self.ground(x, y)
        return z if self.water_level is None else np.maximum(z, self.water_level)

    def intersect(self, d: np.ndarray, max_range: float) -> np.ndarray:
        """Range (N,) float64 to the surface along unit directions d (N, 3) from the origin.

        Rays that do not reach the surface within ``max_range`` get ``inf``. The crossing is
        bracketed between the planes of the highest and lowest surface and found by the Illinois
        (regula falsi) method, each ray leaving the iteration once converged. Where a grazing
        ray crosses a relief bump more than once, a later crossing may be returned (error bounded
        by the relief height).
        """
        t = np.full(len(d), MISS)
        top = self.base + self.relief
        bottom = self.base - self.relief
        if self.water_level is not None:
            bottom = max(bottom, self.water_level)
        down = np.flatnonzero(d[:, 2] < 0)
        dd = d[down]
        a = np.maximum(top / dd[:, 2], 0.0)
        b = np.minimum(bottom / dd[:, 2], max_range)
        fb = self._above(dd, b)
        reach = (a < max_range) & (fb <= 0)
        ray, dd, a, b, fb = down[reach], dd[reach], a[reach], b[reach], fb[reach]
        fa = self._above(dd, a)
        side = np.zeros(len(ray), dtype=np.int8)  # which end moved last: -1 a, +1 b
        for _ in range(_MAX_ITERATIONS):
            with np.errstate(invalid="ignore", divide="ignore"):
                c = np.where(fa > fb, b - fb * (b - a) / (fb - fa), 0.5 * (a + b))
            fc = self._above(dd, c)
            on_b = fc <= 0
            fa = np.where(on_b & (side == 1), 0.5 * fa, fa)
            fb = np.where(~on_b & (side == -1), 0.5 * fb, fb)
            a, fa = np.where(on_b, a, c), np.where(on_b, fa, fc)
            b, fb = np.where(on_b, c, b), np.where(on_b, fc, fb)
            side = np.where(on_b, 1, -1).astype(np.int8)
            done = (np.abs(fc) < _TOLERANCE_M) | (b - a < _TOLERANCE_M)
            t[ray[done]] = c[done]
            keep = ~done
            if not keep.any():
                break
            ray, dd, a, b, fa, fb, side = (v[keep] for v in (ray, dd, a, b, fa, fb, side))
        else:
            t[ray] = 0.5 * (a + b)
        return t

    def _above(self, d: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Height of the points at range t along d above the surface (negative below)."""
        p = d * t[:, None]
        return p[:, 2] - self.surface(p[:, 0], p[:, 1])

    def normals(self, p: np.ndarray) -> np.ndarray:
        """Unit normals (N, 3) of the surface at points p (N, 3) on it (water is flat)."""
        gx = np.zeros(len(p))
        gy = np.zeros(len(p))
        for kx, ky, phase, amp in self.waves:
            c = amp * np.cos(kx * p[:, 0] + ky * p[:, 1] + phase)
            gx += kx * c
            gy += ky * c
        wet = self.is_water(p)
        gx[wet] = 0.0
        gy[wet] = 0.0
        n = np.stack([-gx, -gy, np.ones(len(p))], axis=1)
        return n / np.linalg.norm(n, axis=1, keepdims=True)

    def is_water(self, p: np.ndarray) -> np.ndarray:
        """(N,) bool: the point lies on water (ground below the water level)."""
        if self.water_level is None:
            return np.zeros(len(p), dtype=bool)
        return self.ground(p[:, 0], p[:, 1]) < self.water_level

    def in_patch(self, p: np.ndarray) -> np.ndarray:
        """(N,) bool: the point lies in one of the patches."""
        x, y = p[:, 0:1], p[:, 1:2]
        x0, x1, y0, y1 = (self.patches[:, i] for i in range(4))
        return np.any((x >= x0) & (x < x1) & (y >= y0) & (y < y1), axis=1)

    def label_and_reflectance(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N,) uint8 class and (N,) float32 reflectance of surface points p (N, 3)."""
        label = np.full(len(p), self.label, dtype=np.uint8)
        refl = np.full(len(p), self.reflectance, dtype=np.float32)
        if len(self.patches):
            inside = self.in_patch(p)
            label[inside] = self.patch_label
            refl[inside] = self.patch_reflectance
        wet = self.is_water(p)
        label[wet] = self.water_label
        refl[wet] = self.water_reflectance
        return label, refl


def random_waves(
    rng: np.random.Generator, count: int, amplitude: float, wavelengths: tuple[float, float]
) -> np.ndarray:
    """(count, 4) micro-relief waves with random directions; amplitudes sum to ``amplitude``."""
    direction = rng.uniform(0, 2 * np.pi, count)
    k = 2 * np.pi / rng.uniform(*wavelengths, count)
    amp = rng.dirichlet(np.ones(count)) * amplitude
    phase = rng.uniform(0, 2 * np.pi, count)
    return np.stack([k * np.cos(direction), k * np.sin(direction), phase, amp], axis=1)
