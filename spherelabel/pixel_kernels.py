"""Numba kernels of the feature maps: one pass over the valid pixels per map.

The numpy versions of these made a handful of temporaries each over ~1 M pixels (a synthetic
scan fills 0.7 M pixels of a 540 × 1440 grid; the real Riegl scan 0.2 M), which made the maps
cost a fifth of Stage 1. Formulas and conventions are those of spherelabel.maps.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from .kernel_cache import ensure_fresh

ensure_fresh()  # before a kernel is loaded from numba's cache (kernel_cache)


@nb.njit(cache=True)
def stretch_into(x: np.ndarray, lo: float, hi: float, floor: float, out: np.ndarray) -> int:
    """out = floor + (1 − floor) · clip((x − lo) / (hi − lo), 0, 1) for (Nv,) float32 ``x``;
    floor where ``x`` is not finite. Returns how many were not finite. Needs hi > lo."""
    lo32 = np.float32(lo)
    span32 = np.float32(hi - lo)
    gain = np.float32((1.0 - floor) / (hi - lo))
    floor32 = np.float32(floor)
    bad = 0
    for i in range(x.shape[0]):
        v = x[i]
        if math.isfinite(v):
            out[i] = min(max(v - lo32, np.float32(0.0)), span32) * gain + floor32
        else:
            out[i] = floor32
            bad += 1
    return bad


@nb.njit(cache=True)
def normals_to_rgb(
    normals: np.ndarray, rotation: np.ndarray, saturation: float, floor: float, out: np.ndarray
) -> None:
    """N3 colours of (Nv, 3) scanner-frame normals rotated by the (3, 3) float64 ``rotation``.

    Renormalised after rotation (mean-mode normals are not unit); a normal shorter than 1e-6 or
    not finite gets ``floor``. hue = atan2(ny, nx) / 2π, value = asin(nz) / π + 0.5, HSV → RGB
    by f(n) = v − v·s·clip(min(k, 4 − k), 0, 1), k = (n + 6h) mod 6, n = 5, 3, 1; then scaled
    into [floor, 1]. ``out``: (Nv, 3) float32.
    """
    for i in range(normals.shape[0]):
        a, b, c = np.float64(normals[i, 0]), np.float64(normals[i, 1]), np.float64(normals[i, 2])
        nx = rotation[0, 0] * a + rotation[0, 1] * b + rotation[0, 2] * c
        ny = rotation[1, 0] * a + rotation[1, 1] * b + rotation[1, 2] * c
        nz = rotation[2, 0] * a + rotation[2, 1] * b + rotation[2, 2] * c
        length = math.sqrt(nx * nx + ny * ny + nz * nz)
        if not length > 1e-6:  # NaN too
            out[i, 0] = out[i, 1] = out[i, 2] = floor
            continue
        nx, ny, nz = nx / length, ny / length, nz / length
        h6 = (math.atan2(ny, nx) / (2.0 * math.pi)) % 1.0 * 6.0
        v = math.asin(min(max(nz, -1.0), 1.0)) / math.pi + 0.5
        for ch, n in enumerate((5.0, 3.0, 1.0)):
            k = (h6 + n) % 6.0
            f = v - v * saturation * min(max(min(k, 4.0 - k), 0.0), 1.0)
            out[i, ch] = floor + (1.0 - floor) * f


@nb.njit(cache=True)
def affine3(x: np.ndarray, matrix: np.ndarray, shift: np.ndarray) -> np.ndarray:
    """(N, C) float32 ``x`` @ (C, 3) float64 ``matrix`` − (3,) ``shift`` -> (N, 3) float32
    (float64 sums; a tall-skinny product kept off BLAS, whose threads are slow under load)."""
    n, c = x.shape
    out = np.empty((n, 3), dtype=np.float32)
    for i in range(n):
        s0 = s1 = s2 = 0.0
        for a in range(c):
            v = np.float64(x[i, a])
            s0 += v * matrix[a, 0]
            s1 += v * matrix[a, 1]
            s2 += v * matrix[a, 2]
        out[i, 0] = s0 - shift[0]
        out[i, 1] = s1 - shift[1]
        out[i, 2] = s2 - shift[2]
    return out
