"""The leaf tree of the neighbour search: Morton-ordered points, leaf boxes, candidate leaves.

Points are sorted along a Morton (Z-order) curve and cut into leaves of ``LEAF_SIZE`` consecutive
points; an implicit binary tree over the leaves stores bounding boxes. Queries run by *group*
(``GROUP_LEAVES`` consecutive leaves): a group lists the leaves within the search radius of its
box once, and its points are then searched among those only (spherelabel.search).

The near field is what makes this hard: a 6 cm ball next to the scanner can hold ~16 k points,
and listing them all before capping (a plain ball query) explodes. Here a group's radius is also
bounded by the farthest distance from its box at which candidate leaves already hold k points
(the k nearest neighbours of each of its points lie within it), so in dense regions only the few
nearest leaves are looked at.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np

from .kernel_cache import ensure_fresh

ensure_fresh()  # before a kernel is loaded from numba's cache (kernel_cache)

LEAF_SIZE = 8
GROUP_LEAVES = 8
GROUP_SIZE = LEAF_SIZE * GROUP_LEAVES


@dataclass
class SpatialIndex:
    """Points in Morton order with a leaf tree.

    Attributes:
        points: (M, 3) float32 points in Morton order.
        order: (M,) int64 input index of each sorted point.
        lo, hi: (2P, 3) float32 box corners of the tree nodes (root 1, leaf l at P + l; empty
            nodes have lo = +inf, hi = -inf). P is a power of two >= GROUP_LEAVES.
        n_leaves: leaf l holds sorted points [l·LEAF_SIZE, (l+1)·LEAF_SIZE).
    """

    points: np.ndarray
    order: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    n_leaves: int

    @property
    def size(self) -> int:
        return len(self.points)

    @property
    def n_groups(self) -> int:
        return -(-self.n_leaves // GROUP_LEAVES)


@nb.njit(cache=True, parallel=True)
def _morton_codes(xyz: np.ndarray, origin: np.ndarray, scale: float) -> np.ndarray:
    n = xyz.shape[0]
    codes = np.empty(n, dtype=np.uint64)
    top = (1 << 21) - 1
    for i in nb.prange(n):
        code = np.uint64(0)
        for a in range(3):
            q = int((xyz[i, a] - origin[a]) * scale)
            v = np.uint64(min(max(q, 0), top))
            # spread 21 bits to every third bit
            v = (v | (v << np.uint64(32))) & np.uint64(0x1F00000000FFFF)
            v = (v | (v << np.uint64(16))) & np.uint64(0x1F0000FF0000FF)
            v = (v | (v << np.uint64(8))) & np.uint64(0x100F00F00F00F00F)
            v = (v | (v << np.uint64(4))) & np.uint64(0x10C30C30C30C30C3)
            v = (v | (v << np.uint64(2))) & np.uint64(0x1249249249249249)
            code |= v << np.uint64(a)
        codes[i] = code
    return codes


@nb.njit(cache=True, parallel=True)
def _tree_boxes(pts: np.ndarray, n_leaves: int, p2: int) -> tuple[np.ndarray, np.ndarray]:
    lo = np.full((2 * p2, 3), np.inf, dtype=np.float32)
    hi = np.full((2 * p2, 3), -np.inf, dtype=np.float32)
    m = pts.shape[0]
    for leaf in nb.prange(n_leaves):
        node = p2 + leaf
        for s in range(leaf * LEAF_SIZE, min((leaf + 1) * LEAF_SIZE, m)):
            for a in range(3):
                lo[node, a] = min(lo[node, a], pts[s, a])
                hi[node, a] = max(hi[node, a], pts[s, a])
    width = p2
    while width > 1:
        width //= 2
        for node in range(width, 2 * width):
            for a in range(3):
                lo[node, a] = min(lo[2 * node, a], lo[2 * node + 1, a])
                hi[node, a] = max(hi[2 * node, a], hi[2 * node + 1, a])
    return lo, hi


def build_index(xyz: np.ndarray) -> SpatialIndex:
    """Morton-sort (M, 3) float32 points (M >= 1) and build the leaf tree."""
    pts = np.ascontiguousarray(xyz, dtype=np.float32).reshape(-1, 3)
    origin = pts.min(axis=0).astype(np.float64)
    extent = float((pts.max(axis=0) - origin).max())
    scale = ((1 << 21) - 1) / extent if extent > 0 else 0.0
    order = np.argsort(_morton_codes(pts, origin, scale), kind="stable")
    sorted_pts = np.ascontiguousarray(pts[order])
    n_leaves = max(1, -(-len(pts) // LEAF_SIZE))
    p2 = max(GROUP_LEAVES, 1 << math.ceil(math.log2(n_leaves)))
    lo, hi = _tree_boxes(sorted_pts, n_leaves, p2)
    return SpatialIndex(sorted_pts, order.astype(np.int64), lo, hi, n_leaves)


@nb.njit(cache=True, inline="always")
def box_gap2(lo: np.ndarray, hi: np.ndarray, a: int, b: int) -> float:
    """Smallest squared distance between boxes a and b (float64 of exact float32 differences)."""
    d2 = 0.0
    for ax in range(3):
        g = max(np.float64(lo[b, ax]) - hi[a, ax], np.float64(lo[a, ax]) - hi[b, ax], 0.0)
        d2 += g * g
    return d2


@nb.njit(cache=True, inline="always")
def _box_far2(lo: np.ndarray, hi: np.ndarray, a: int, b: int) -> float:
    """Largest squared distance between a point of box a and a point of box b."""
    d2 = 0.0
    for ax in range(3):
        g = max(np.float64(hi[b, ax]) - lo[a, ax], np.float64(hi[a, ax]) - lo[b, ax])
        d2 += g * g
    return d2


@nb.njit(cache=True, inline="always")
def _point_gap2(lo: np.ndarray, hi: np.ndarray, node: int, x: float, y: float, z: float) -> float:
    gx = max(lo[node, 0] - x, x - hi[node, 0], 0.0)
    gy = max(lo[node, 1] - y, y - hi[node, 1], 0.0)
    gz = max(lo[node, 2] - z, z - hi[node, 2], 0.0)
    return gx * gx + gy * gy + gz * gz


@nb.njit(cache=True)
def candidate_leaves(
    lo: np.ndarray, hi: np.ndarray, group: int, r2: float, stack: np.ndarray, out: np.ndarray
) -> int:
    """Leaves whose box lies within sqrt(r2) of the group's box, ascending; returns their count."""
    p2 = lo.shape[0] // 2
    node = p2 // GROUP_LEAVES + group
    stack[0] = 1
    top = 1
    count = 0
    while top > 0:
        top -= 1
        cur = stack[top]
        if lo[cur, 0] > hi[cur, 0] or box_gap2(lo, hi, cur, node) > r2:
            continue
        if cur >= p2:
            out[count] = cur - p2
            count += 1
        else:
            stack[top] = 2 * cur + 1
            stack[top + 1] = 2 * cur
            top += 2
    return count


@nb.njit(cache=True)
def group_bound(
    lo: np.ndarray, hi: np.ndarray, n_points: int, group: int, need: int, r2: float
) -> float:
    """min(r², the group box's squared diagonal) when the group itself holds ``need`` points:
    then each of its points has its ``need`` nearest within that diagonal."""
    p2 = lo.shape[0] // 2
    node = p2 // GROUP_LEAVES + group
    if min((group + 1) * GROUP_SIZE, n_points) - group * GROUP_SIZE < need:
        return r2
    # a hair of slack covers the rounding of the float64 sums
    return min(r2, _box_far2(lo, hi, node, node) * (1.0 + 1e-9))


@nb.njit(cache=True)
def tighten_candidates(
    lo: np.ndarray,
    hi: np.ndarray,
    n_points: int,
    group: int,
    cand: np.ndarray,
    nc: int,
    need: int,
    r2: float,
    far: np.ndarray,
) -> tuple[int, float]:
    """Shrink the group's bound to the farthest distance F at which candidate leaves hold
    ``need`` points (every point of the group has its ``need`` nearest within F), and drop the
    candidates farther than F from the group's box. Returns (new count, min(r2, F²))."""
    p2 = lo.shape[0] // 2
    node = p2 // GROUP_LEAVES + group
    for c in range(nc):
        far[c] = _box_far2(lo, hi, node, p2 + cand[c])
    full = n_points % LEAF_SIZE == 0 or cand[nc - 1] != (n_points - 1) // LEAF_SIZE
    leaves = -(-need // LEAF_SIZE)
    bound = r2
    if full and nc >= leaves:  # every candidate holds LEAF_SIZE points: no sort needed
        bound = min(r2, _kth_smallest(far, nc, leaves - 1) * (1.0 + 1e-9))
    elif not full:
        order = np.argsort(far[:nc])
        have = 0
        for i in range(nc):
            lf = cand[order[i]]
            have += min((lf + 1) * LEAF_SIZE, n_points) - lf * LEAF_SIZE
            if have >= need:
                # a hair of slack covers the rounding of the float64 sums
                bound = min(r2, far[order[i]] * (1.0 + 1e-9))
                break
    kept = 0
    for c in range(nc):
        lf = cand[c]
        cand[kept] = lf
        kept += box_gap2(lo, hi, node, p2 + lf) <= bound
    return kept, bound


@nb.njit(cache=True)
def _kth_smallest(a: np.ndarray, n: int, kth: int) -> float:
    """The ``kth`` (0-based) smallest of a[:n], reordering a[:n] (Hoare quickselect)."""
    left, right = 0, n - 1
    while left < right:
        pivot = a[(left + right) >> 1]
        i, j = left, right
        while i <= j:
            while a[i] < pivot:
                i += 1
            while a[j] > pivot:
                j -= 1
            if i <= j:
                a[i], a[j] = a[j], a[i]
                i += 1
                j -= 1
        if kth <= j:
            right = j
        elif kth >= i:
            left = i
        else:
            return a[kth]
    return a[kth]
