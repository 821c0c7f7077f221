"""Closed-form eigen-decomposition of symmetric 3×3 covariance matrices (numba kernels).

1. Eigenvalue estimates from the trigonometric solution of the characteristic cubic (Smith 1961).
2. The eigenvector of the most isolated eigenvalue (λ1 for a plane, λ3 for a line) from the
   largest cross product of two rows of ``C − λ·I``: accurate because that eigenvalue is simple.
3. Its eigenvalue again as the Rayleigh quotient, and the other two from the 2×2 matrix of C on
   the orthogonal plane (stable hypot formula).

The cubic alone loses half the digits at a double root (a line: λ1 = λ2 ≈ 0 come out as
±1e-8·λ3); steps 2–3 keep every eigenvalue within ~1e-16·λ3 and give a normal for lines too.
Everything is float64 and ``fastmath`` is off.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from .kernel_cache import ensure_fresh

ensure_fresh()  # before a kernel is loaded from numba's cache (kernel_cache)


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


@nb.njit(cache=True, inline="always")
def sym3_eigen(
    a00: float, a01: float, a02: float, a11: float, a12: float, a22: float
) -> tuple[float, float, float, float, float, float]:
    """(l1, l2, l3, nx, ny, nz): ascending eigenvalues and the unit eigenvector of l1."""
    e1, e2, e3 = sym3_eigenvalues(a00, a01, a02, a11, a12, a22)
    lam = e3 if e2 - e1 < e3 - e2 else e1  # the isolated one
    ux, uy, uz = sym3_smallest_vector(a00, a01, a02, a11, a12, a22, lam)
    # orthonormal basis (p, q) of the plane orthogonal to u
    if abs(ux) <= abs(uy) and abs(ux) <= abs(uz):
        px, py, pz = 0.0, -uz, uy
    elif abs(uy) <= abs(uz):
        px, py, pz = uz, 0.0, -ux
    else:
        px, py, pz = -uy, ux, 0.0
    inv = 1.0 / math.sqrt(px * px + py * py + pz * pz)
    px, py, pz = px * inv, py * inv, pz * inv
    qx, qy, qz = uy * pz - uz * py, uz * px - ux * pz, ux * py - uy * px
    # C applied to u, p, q
    cux = a00 * ux + a01 * uy + a02 * uz
    cuy = a01 * ux + a11 * uy + a12 * uz
    cuz = a02 * ux + a12 * uy + a22 * uz
    cpx = a00 * px + a01 * py + a02 * pz
    cpy = a01 * px + a11 * py + a12 * pz
    cpz = a02 * px + a12 * py + a22 * pz
    cqx = a00 * qx + a01 * qy + a02 * qz
    cqy = a01 * qx + a11 * qy + a12 * qz
    cqz = a02 * qx + a12 * qy + a22 * qz
    lu = ux * cux + uy * cuy + uz * cuz
    m00 = px * cpx + py * cpy + pz * cpz
    m01 = px * cqx + py * cqy + pz * cqz
    m11 = qx * cqx + qy * cqy + qz * cqz
    mean = 0.5 * (m00 + m11)
    half = math.hypot(0.5 * (m00 - m11), m01)
    mu1, mu2 = mean - half, mean + half
    if lam == e1:  # plane-like: u is the normal
        l1, l2, l3 = lu, mu1, mu2
        if l2 < l1:  # estimates nearly equal: keep the order
            l1, l2 = l2, l1
        return l1, l2, l3, ux, uy, uz
    # line-like: the normal is the eigenvector of mu1 in the (p, q) plane
    if half <= 0.0:
        ca, cb = 1.0, 0.0
    else:
        # (m01, mu1 - m00) and (mu1 - m11, m01) are both eigenvectors; take the longer
        v0a, v0b = m01, mu1 - m00
        v1a, v1b = mu1 - m11, m01
        if v0a * v0a + v0b * v0b >= v1a * v1a + v1b * v1b:
            ca, cb = v0a, v0b
        else:
            ca, cb = v1a, v1b
        inv = 1.0 / math.sqrt(ca * ca + cb * cb)
        ca, cb = ca * inv, cb * inv
    l1, l2, l3 = mu1, mu2, lu
    if l3 < l2:
        l2, l3 = l3, l2
    return l1, l2, l3, ca * px + cb * qx, ca * py + cb * qy, ca * pz + cb * qz


@nb.njit(cache=True, parallel=True)
def eigen_batch(cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ascending eigenvalues (M, 3) and unit eigenvectors of λ1 (M, 3) of (M, 3, 3) float64.

    For tests and callers that already hold covariance matrices; the feature kernel inlines the
    scalar function instead so no (M, 3, 3) array is needed.
    """
    m = cov.shape[0]
    vals = np.empty((m, 3), dtype=np.float64)
    vecs = np.empty((m, 3), dtype=np.float64)
    for i in nb.prange(m):
        c = cov[i]
        l1, l2, l3, vx, vy, vz = sym3_eigen(c[0, 0], c[0, 1], c[0, 2], c[1, 1], c[1, 2], c[2, 2])
        vals[i, 0], vals[i, 1], vals[i, 2] = l1, l2, l3
        vecs[i, 0], vecs[i, 1], vecs[i, 2] = vx, vy, vz
    return vals, vecs
