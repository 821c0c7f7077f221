"""Closed-form eigen-decomposition of symmetric 3×3 covariance matrices (numba kernels).

Eigenvalues by the trigonometric solution of the characteristic cubic (Smith 1961), the normal
(eigenvector of the smallest eigenvalue) from the largest cross product of two rows of
``C − λ1·I``. Everything is float64 and ``fastmath`` is off: the smallest eigenvalue of a plane is
~1e-6 of the largest, and reordered float sums would eat those digits.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np


@nb.njit(cache=True, inline="always")
def sym3_eigenvalues(
    a00: float, a01: float, a02: float, a11: float, a12: float, a22: float
) -> tuple[float, float, float]:
    """Ascending eigenvalues l1 <= l2 <= l3 of [[a00,a01,a02],[a01,a11,a12],[a02,a12,a22]]."""
    q = (a00 + a11 + a22) / 3.0
    p1 = a01 * a01 + a02 * a02 + a12 * a12
    b00 = a00 - q
    b11 = a11 - q
    b22 = a22 - q
    p2 = b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * p1
    if p2 <= 0.0:
        return q, q, q
    p = math.sqrt(p2 / 6.0)
    # det(B) / 2 with B = (A - qI) / p
    det = (
        b00 * (b11 * b22 - a12 * a12)
        - a01 * (a01 * b22 - a12 * a02)
        + a02 * (a01 * a12 - b11 * a02)
    )
    r = det / (2.0 * p * p * p)
    r = min(max(r, -1.0), 1.0)
    phi = math.acos(r) / 3.0
    l3 = q + 2.0 * p * math.cos(phi)
    l1 = q + 2.0 * p * math.cos(phi + 2.0 * math.pi / 3.0)
    l2 = 3.0 * q - l1 - l3
    # rounding can break the order by ~1 ulp of l3
    if l2 < l1:
        l1, l2 = l2, l1
    if l3 < l2:
        l2, l3 = l3, l2
    return l1, l2, l3


@nb.njit(cache=True, inline="always")
def sym3_smallest_vector(
    a00: float, a01: float, a02: float, a11: float, a12: float, a22: float, lam: float
) -> tuple[float, float, float]:
    """Unit eigenvector of eigenvalue ``lam`` (the smallest); any unit vector if it is triple."""
    r0x, r0y, r0z = a00 - lam, a01, a02
    r1x, r1y, r1z = a01, a11 - lam, a12
    r2x, r2y, r2z = a02, a12, a22 - lam
    # the null vector of C - lam I is parallel to the cross product of any two independent rows
    c0x, c0y, c0z = r0y * r1z - r0z * r1y, r0z * r1x - r0x * r1z, r0x * r1y - r0y * r1x
    c1x, c1y, c1z = r0y * r2z - r0z * r2y, r0z * r2x - r0x * r2z, r0x * r2y - r0y * r2x
    c2x, c2y, c2z = r1y * r2z - r1z * r2y, r1z * r2x - r1x * r2z, r1x * r2y - r1y * r2x
    n0 = c0x * c0x + c0y * c0y + c0z * c0z
    n1 = c1x * c1x + c1y * c1y + c1z * c1z
    n2 = c2x * c2x + c2y * c2y + c2z * c2z
    best = max(n0, n1, n2)
    s0 = r0x * r0x + r0y * r0y + r0z * r0z
    s1 = r1x * r1x + r1y * r1y + r1z * r1z
    s2 = r2x * r2x + r2y * r2y + r2z * r2z
    scale = max(s0, s1, s2)
    if best > 1e-20 * scale * scale:
        if best == n0:
            vx, vy, vz = c0x, c0y, c0z
        elif best == n1:
            vx, vy, vz = c1x, c1y, c1z
        else:
            vx, vy, vz = c2x, c2y, c2z
        inv = 1.0 / math.sqrt(best)
        return vx * inv, vy * inv, vz * inv
    if scale <= 0.0:
        return 0.0, 0.0, 1.0
    # repeated smallest eigenvalue (a line): any vector orthogonal to the largest row will do
    if scale == s0:
        ux, uy, uz = r0x, r0y, r0z
    elif scale == s1:
        ux, uy, uz = r1x, r1y, r1z
    else:
        ux, uy, uz = r2x, r2y, r2z
    # cross with the coordinate axis least aligned with u
    if abs(ux) <= abs(uy) and abs(ux) <= abs(uz):
        vx, vy, vz = 0.0, -uz, uy
    elif abs(uy) <= abs(uz):
        vx, vy, vz = uz, 0.0, -ux
    else:
        vx, vy, vz = -uy, ux, 0.0
    inv = 1.0 / math.sqrt(vx * vx + vy * vy + vz * vz)
    return vx * inv, vy * inv, vz * inv


@nb.njit(cache=True, parallel=True)
def eigen_batch(cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ascending eigenvalues (M, 3) and smallest-eigenvalue unit vectors (M, 3) of (M, 3, 3) float64.

    For tests and callers that already hold covariance matrices; the feature kernel inlines the
    scalar functions instead so no (M, 3, 3) array is needed.
    """
    m = cov.shape[0]
    vals = np.empty((m, 3), dtype=np.float64)
    vecs = np.empty((m, 3), dtype=np.float64)
    for i in nb.prange(m):
        c = cov[i]
        l1, l2, l3 = sym3_eigenvalues(c[0, 0], c[0, 1], c[0, 2], c[1, 1], c[1, 2], c[2, 2])
        vx, vy, vz = sym3_smallest_vector(
            c[0, 0], c[0, 1], c[0, 2], c[1, 1], c[1, 2], c[2, 2], l1
        )
        vals[i, 0], vals[i, 1], vals[i, 2] = l1, l2, l3
        vecs[i, 0], vecs[i, 1], vecs[i, 2] = vx, vy, vz
    return vals, vecs
