"""The fused numba kernel behind ``compute_features``: neighbours, covariance, eigen-decomposition.

Per query group of the leaf tree (spherelabel.neighbours) the candidate leaves are gathered once;
per point, the exact capped neighbourhood is found among them (spherelabel.search), its
covariance 1/(N−1) summed relative to the point, decomposed in closed form (spherelabel.eigen)
and the normal oriented toward the scanner. No neighbour list outlives its point: nothing of
size (N, k) is ever allocated.

Adaptive radius: the (k+1)-th smallest distance (the k-th neighbour, itself excluded) gives
r_i = clamp(scale · d_(k), r_min, r_max); the ``max_neighbors`` nearest within r_i are kept.
No ``fastmath``: the smallest eigenvalue of a plane is ~1e-6 of the largest.

numba's on-disk cache keys this kernel on this file only, though it embeds spherelabel.search,
.neighbours and .eigen: spherelabel.kernel_cache drops the cache when any kernel source changes.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from .eigen import sym3_eigen
from .kernel_cache import ensure_fresh
from .neighbours import GROUP_SIZE
from .search import GUESS_SLACK, neighbourhood, new_workspace, open_group

ensure_fresh()  # before a kernel is loaded from numba's cache (kernel_cache)


@nb.njit(cache=True)
def _sums(
    cpts: np.ndarray, so: np.ndarray, n: int, x: float, y: float, z: float, acc: np.ndarray
) -> None:
    """acc = count, Σd, Σd dᵀ of the n neighbours relative to the query (small values: exact)."""
    sx = sy = sz = sxx = sxy = sxz = syy = syz = szz = 0.0
    for t in range(n):
        o = so[t]
        dx = cpts[0, o] - x
        dy = cpts[1, o] - y
        dz = cpts[2, o] - z
        sx += dx
        sy += dy
        sz += dz
        sxx += dx * dx
        sxy += dx * dy
        sxz += dx * dz
        syy += dy * dy
        syz += dy * dz
        szz += dz * dz
    acc[0], acc[1], acc[2], acc[3] = n, sx, sy, sz
    acc[4], acc[5], acc[6], acc[7], acc[8], acc[9] = sxx, sxy, sxz, syy, syz, szz


@nb.njit(cache=True, parallel=True)
def feature_kernel(
    pts: np.ndarray,
    key: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    n_leaves: int,
    query: np.ndarray,
    groups: np.ndarray,
    heap_k: int,
    cap: int,
    r2: float,
    adaptive: bool,
    k: int,
    scale: float,
    r_min: float,
    r_max: float,
    min_n: int,
    out_eig: np.ndarray,
    out_nrm: np.ndarray,
    out_cnt: np.ndarray,
    out_rad: np.ndarray,
    units: int,
) -> None:
    """Features of the sorted points of ``groups`` flagged in ``query``, written at their sorted
    positions. ``heap_k`` is how many nearest neighbours the group bound must guarantee.
    The groups are cut into ``units`` runs handed out dynamically (numba's parallel chunk size
    1), so a thread that the OS pauses on a shared machine does not hold the others up."""
    m = pts.shape[0]
    ng = groups.shape[0]
    radius = np.sqrt(r2)
    per_unit = -(-ng // units)
    for unit in nb.prange(units):
        ws = new_workspace(n_leaves, 4096)
        acc = np.empty(10, dtype=np.float64)
        reach = 0.0  # carried over from the previous group: its points are near
        for t in range(unit * per_unit, min((unit + 1) * per_unit, ng)):
            g = groups[t]
            ws, runs, gr2 = open_group(pts, key, lo, hi, g, heap_k, r2, ws)
            n = 0
            for s in range(g * GROUP_SIZE, min((g + 1) * GROUP_SIZE, m)):
                if not query[s]:
                    continue
                x, y, z = np.float64(pts[s, 0]), np.float64(pts[s, 1]), np.float64(pts[s, 2])
                n, r_i, reach = neighbourhood(
                    x, y, z, ws, runs, gr2, GUESS_SLACK * reach, n, heap_k, cap, adaptive, k,
                    scale, r_min, r_max,
                )  # fmt: skip
                out_rad[s] = r_i if adaptive else radius
                out_cnt[s] = n
                _sums(ws[7], ws[10], n, x, y, z, acc)
                _eigen_out(acc, x, y, z, min_n, s, out_eig, out_nrm)


@nb.njit(cache=True)
def _eigen_out(
    acc: np.ndarray,
    qx: float,
    qy: float,
    qz: float,
    min_n: int,
    s: int,
    out_eig: np.ndarray,
    out_nrm: np.ndarray,
) -> None:
    n = acc[0]
    if n < min_n:
        for a in range(3):
            out_eig[s, a] = np.nan
            out_nrm[s, a] = np.nan
        return
    sx, sy, sz = acc[1], acc[2], acc[3]
    inv = 1.0 / n
    den = 1.0 / (n - 1.0)
    # sums are relative to the query point: small numbers, one pass is exact enough in float64
    c00 = (acc[4] - sx * sx * inv) * den
    c01 = (acc[5] - sx * sy * inv) * den
    c02 = (acc[6] - sx * sz * inv) * den
    c11 = (acc[7] - sy * sy * inv) * den
    c12 = (acc[8] - sy * sz * inv) * den
    c22 = (acc[9] - sz * sz * inv) * den
    l1, l2, l3, vx, vy, vz = sym3_eigen(c00, c01, c02, c11, c12, c22)
    if not l3 > 0.0:  # all neighbours at one spot
        for a in range(3):
            out_eig[s, a] = np.nan
            out_nrm[s, a] = np.nan
        return
    if vx * qx + vy * qy + vz * qz > 0.0:  # face the scanner at the origin
        vx, vy, vz = -vx, -vy, -vz
    out_eig[s, 0] = max(l1, 0.0)
    out_eig[s, 1] = max(l2, 0.0)
    out_eig[s, 2] = l3
    out_nrm[s, 0] = vx
    out_nrm[s, 1] = vy
    out_nrm[s, 2] = vz
