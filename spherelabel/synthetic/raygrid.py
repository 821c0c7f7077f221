"""The scanner's beam directions and the culling of (ray, primitive) pairs.

Beams lie on a zenith × azimuth grid in the scanner frame (row = zenith step, column = azimuth
step, like ``spherelabel.projection``), each jittered inside its own cell. Because a beam never
leaves its cell, the beams that can hit a primitive are exactly the cells of the primitive's
angular bounding box: a block of rows and a (periodic) run of columns. Pairs are generated per
block, so the caster never tests a ray against a primitive it cannot see, and no Python loop runs
over rays or primitives.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class AngularBlocks:
    """Per primitive (K,) int64: first row, row count, first column (may be < 0), column count.

    A primitive outside the field of view or beyond range has ``rows == 0``.
    """

    row0: np.ndarray
    rows: np.ndarray
    col0: np.ndarray
    cols: np.ndarray

    @property
    def pairs(self) -> np.ndarray:
        """(K,) int64 number of beams each primitive is tested against."""
        return self.rows * self.cols


@dataclass(frozen=True)
class RayGrid:
    """Beams every ``step_v_deg`` over zenith [zenith_min_deg, zenith_max_deg] and every
    ``step_h_deg`` over azimuth [0°, 360°).

    ``z_sign`` = -1 mirrors the beams in the horizontal plane (an upside-down scanner): the scene
    then sees zenith 180° − θ for beam zenith θ, as ``GridParams(inverted=True)`` expects.
    """

    step_v_deg: float
    step_h_deg: float
    zenith_min_deg: float
    zenith_max_deg: float
    z_sign: float = 1.0

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) beams: rows over the zenith span (a last partial row included), columns 360°."""
        rows = math.ceil((self.zenith_max_deg - self.zenith_min_deg) / self.step_v_deg - 1e-9)
        return rows, round(360.0 / self.step_h_deg)

    def directions(self, jitter: float, rng: np.random.Generator) -> np.ndarray:
        """(H·W, 3) float64 unit beam directions in the scene frame, row-major.

        Each beam's zenith and azimuth are jittered uniformly by ±``jitter`` steps (< 0.5) around
        its cell centre, so beams stay inside their cells (a partial last row is clamped to the
        largest zenith).
        """
        h, w = self.shape
        rows = np.arange(h)[:, None] + 0.5 + rng.uniform(-jitter, jitter, (h, w))
        cols = np.arange(w)[None, :] + 0.5 + rng.uniform(-jitter, jitter, (h, w))
        theta = math.radians(self.zenith_min_deg) + rows * math.radians(self.step_v_deg)
        theta = np.minimum(theta, math.radians(self.zenith_max_deg)).ravel()
        phi = (cols * math.radians(self.step_h_deg)).ravel()
        sin_t = np.sin(theta)
        return np.stack(
            [sin_t * np.cos(phi), sin_t * np.sin(phi), self.z_sign * np.cos(theta)], axis=1
        )

    def blocks(self, lo: np.ndarray, hi: np.ndarray, max_range: float) -> AngularBlocks:
        """The cells covering each axis-aligned box lo–hi ((K, 3) float64, scene frame).

        In the (ρ, z) half-plane a box's points fill the rectangle [ρmin, ρmax] × [zmin, zmax], so
        the extreme zenith angles are at its corners; the azimuth span of a footprint that does
        not contain the scanner's axis is spanned by its four corners.
        """
        h, w = self.shape
        step_v, step_h = math.radians(self.step_v_deg), math.radians(self.step_h_deg)
        z0, z1 = self.z_sign * lo[:, 2], self.z_sign * hi[:, 2]
        z0, z1 = np.minimum(z0, z1), np.maximum(z0, z1)
        near_x = np.clip(0.0, lo[:, 0], hi[:, 0])
        near_y = np.clip(0.0, lo[:, 1], hi[:, 1])
        rho_min = np.hypot(near_x, near_y)
        cx = np.stack([lo[:, 0], hi[:, 0], hi[:, 0], lo[:, 0]], axis=1)
        cy = np.stack([lo[:, 1], lo[:, 1], hi[:, 1], hi[:, 1]], axis=1)
        rho_max = np.hypot(cx, cy).max(axis=1)
        corners = [np.arctan2(r, z) for r in (rho_min, rho_max) for z in (z0, z1)]
        theta_min = np.minimum.reduce(corners)
        theta_max = np.maximum.reduce(corners)
        t_lo = math.radians(self.zenith_min_deg)
        row0 = np.floor((theta_min - t_lo) / step_v).astype(np.int64)
        row1 = np.floor((theta_max - t_lo) / step_v).astype(np.int64)
        row0, row1 = np.clip(row0, 0, h - 1), np.clip(row1, 0, h - 1)
        near = np.linalg.norm(np.clip(0.0, lo, hi), axis=1)
        visible = (theta_max >= t_lo) & (theta_min <= math.radians(self.zenith_max_deg))
        visible &= near < max_range
        centre = np.arctan2(cy.mean(axis=1), cx.mean(axis=1))
        delta = np.mod(np.arctan2(cy, cx) - centre[:, None] + np.pi, 2 * np.pi) - np.pi
        col0 = np.floor((centre + delta.min(axis=1)) / step_h).astype(np.int64)
        col1 = np.floor((centre + delta.max(axis=1)) / step_h).astype(np.int64)
        cols = np.minimum(col1 - col0 + 1, w)
        around = rho_min == 0  # the scanner's vertical axis passes through the footprint
        col0 = np.where(around, 0, col0)
        cols = np.where(around, w, cols)
        rows = np.where(visible, row1 - row0 + 1, 0)
        return AngularBlocks(row0=row0, rows=rows, col0=col0, cols=cols)

    def pairs(
        self, blocks: AngularBlocks, max_pairs: int
    ) -> Iterator[tuple[np.ndarray, np.ndarray]]:
        """Chunks of (primitive (P,) int64, flat beam index (P,) int64) pairs, ≤ ``max_pairs``
        each unless a single primitive needs more; chunks follow the primitive order."""
        _, w = self.shape
        count = blocks.pairs
        todo = np.flatnonzero(count > 0)
        if not len(todo):
            return
        ends = np.cumsum(count[todo])
        start = 0
        while start < len(todo):
            base = ends[start - 1] if start else 0
            stop = max(int(np.searchsorted(ends, base + max_pairs, side="right")), start + 1)
            prim = todo[start:stop]
            n = count[prim]
            k = np.repeat(prim, n)
            local = np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)
            ncol = blocks.cols[k]
            row = blocks.row0[k] + local // ncol
            col = np.mod(blocks.col0[k] + local % ncol, w)
            yield k, row * w + col
            start = stop
