"""Exact "the k nearest points within a radius" search on a Morton-ordered leaf tree (numba).

Points are sorted along a Morton (Z-order) curve and cut into leaves of ``LEAF_SIZE`` consecutive
points; an implicit binary tree over the leaves stores bounding boxes. Queries run by *group*
(``GROUP_LEAVES`` consecutive leaves): a group gathers the leaves within the search radius of its
box once, then each of its points scans those leaves (skipping any whose box is farther than the
current bound) and appends in-bound candidates to a small buffer without branching; when the
buffer fills, a quickselect keeps the k nearest and the bound shrinks to the k-th distance.
Candidates are ordered by (squared distance, key) with key = the point's input index, so ties
are broken by index and the result does not depend on tiling or visiting order.

The near field is what makes this hard: a 6 cm ball next to the scanner can hold ~16 k points, and
listing them all before capping (a plain ball query) explodes. Here the search radius of a group
is also bounded by the farthest distance from its box at which candidate leaves hold k points
(the k nearest neighbours of each of its points lie within it), so in dense regions only a few
leaves are looked at.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np

LEAF_SIZE = 8
GROUP_LEAVES = 4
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
def _box_gap2(lo: np.ndarray, hi: np.ndarray, a: int, b: int) -> float:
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
        if lo[cur, 0] > hi[cur, 0] or _box_gap2(lo, hi, cur, node) > r2:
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
def tighten_candidates(
    lo: np.ndarray, hi: np.ndarray, n_points: int, group: int, cand: np.ndarray, nc: int,
    need: int, r2: float, far: np.ndarray,
) -> tuple[int, float]:  # fmt: skip
    """Shrink the group's bound to the farthest distance F at which candidate leaves hold
    ``need`` points (every point of the group has its ``need`` nearest within F), and drop the
    candidates farther than F from the group's box. Returns (new count, min(r2, F²))."""
    p2 = lo.shape[0] // 2
    node = p2 // GROUP_LEAVES + group
    for c in range(nc):
        far[c] = _box_far2(lo, hi, node, p2 + cand[c])
    order = np.argsort(far[:nc])
    have = 0
    bound = r2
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
        kept += _box_gap2(lo, hi, node, p2 + lf) <= bound
    return kept, bound


@nb.njit(cache=True, inline="always")
def _before(bd: np.ndarray, bj: np.ndarray, key: np.ndarray, a: int, b: int) -> bool:
    return bd[a] < bd[b] or (bd[a] == bd[b] and key[bj[a]] < key[bj[b]])


@nb.njit(cache=True, inline="always")
def _swap(bd: np.ndarray, bj: np.ndarray, a: int, b: int) -> None:
    bd[a], bd[b] = bd[b], bd[a]
    bj[a], bj[b] = bj[b], bj[a]


@nb.njit(cache=True)
def select_nearest(bd: np.ndarray, bj: np.ndarray, key: np.ndarray, n: int, k: int) -> int:
    """Quickselect: move the k smallest of the first n entries by (bd, key[bj]) to the front.

    Afterwards entry k-1 is the k-th smallest. Returns min(n, k).
    """
    if n <= k:
        return n
    left, right = 0, n - 1
    target = k - 1
    while right > left:
        mid = (left + right) // 2
        # median of three as pivot, parked at ``right``
        if _before(bd, bj, key, mid, left):
            _swap(bd, bj, mid, left)
        if _before(bd, bj, key, right, left):
            _swap(bd, bj, right, left)
        if _before(bd, bj, key, mid, right):
            _swap(bd, bj, mid, right)
        store = left
        for i in range(left, right):
            if _before(bd, bj, key, i, right):
                _swap(bd, bj, i, store)
                store += 1
        _swap(bd, bj, store, right)
        if store == target:
            break
        if store < target:
            left = store + 1
        else:
            right = store - 1
    return k


@nb.njit(cache=True)
def sort_nearest(bd: np.ndarray, bj: np.ndarray, key: np.ndarray, n: int) -> None:
    """Sort the first n entries ascending by (bd, key[bj]) (insertion sort; n is small)."""
    for a in range(1, n):
        b = a
        while b > 0 and _before(bd, bj, key, b, b - 1):
            _swap(bd, bj, b, b - 1)
            b -= 1


@nb.njit(cache=True)
def new_workspace(n_leaves: int, k: int) -> tuple:  # type: ignore[type-arg]
    """(stack, cand, cbox, cstart, gap, cpts, cj, bd, bj): sized for n_leaves leaves and k nearest."""
    stack = np.empty(128, dtype=np.int64)
    cand = np.empty(n_leaves, dtype=np.int64)
    cbox = np.empty((6, n_leaves), dtype=np.float64)
    cstart = np.empty(n_leaves + 1, dtype=np.int64)
    gap = np.empty(n_leaves, dtype=np.float64)
    cpts = np.empty((3, 4096), dtype=np.float64)
    cj = np.empty(4096, dtype=np.int64)
    bd = np.empty(3 * k + LEAF_SIZE, dtype=np.float64)
    bj = np.empty(3 * k + LEAF_SIZE, dtype=np.int64)
    return stack, cand, cbox, cstart, gap, cpts, cj, bd, bj


@nb.njit(cache=True)
def gather_candidates(
    pts: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    cand: np.ndarray,
    nc: int,
    cbox: np.ndarray,
    cstart: np.ndarray,
    cpts: np.ndarray,
    cj: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Copy the candidate leaves' boxes and points into contiguous float64 SoA buffers.

    Contiguous rows let the per-point loops vectorise; the point buffers grow when needed and
    are returned (possibly new).
    """
    p2 = lo.shape[0] // 2
    m = pts.shape[0]
    need = 0
    for c in range(nc):
        need += min((cand[c] + 1) * LEAF_SIZE, m) - cand[c] * LEAF_SIZE
    if need > cj.shape[0]:
        size = max(need, 2 * cj.shape[0])
        cpts = np.empty((3, size), dtype=np.float64)
        cj = np.empty(size, dtype=np.int64)
    n = 0
    for c in range(nc):
        lf = cand[c]
        node = p2 + lf
        for a in range(3):
            cbox[a, c] = lo[node, a]
            cbox[3 + a, c] = hi[node, a]
        cstart[c] = n
        for t in range(lf * LEAF_SIZE, min((lf + 1) * LEAF_SIZE, m)):
            cpts[0, n] = pts[t, 0]
            cpts[1, n] = pts[t, 1]
            cpts[2, n] = pts[t, 2]
            cj[n] = t
            n += 1
    cstart[nc] = n
    return cpts, cj


@nb.njit(cache=True)
def nearest_of_point(
    x: float,
    y: float,
    z: float,
    key: np.ndarray,
    nc: int,
    cbox: np.ndarray,
    cstart: np.ndarray,
    gap: np.ndarray,
    cpts: np.ndarray,
    cj: np.ndarray,
    k: int,
    r2: float,
    bd: np.ndarray,
    bj: np.ndarray,
) -> int:
    """The k nearest gathered candidates within sqrt(r2) of (x, y, z): in bd/bj[:count], unordered.

    ``bd`` gets float64 squared distances, ``bj`` sorted positions; both need 3k + LEAF_SIZE entries.
    """
    for c in range(nc):  # vectorised: distance from the point to every candidate box
        gx = max(cbox[0, c] - x, x - cbox[3, c], 0.0)
        gy = max(cbox[1, c] - y, y - cbox[4, c], 0.0)
        gz = max(cbox[2, c] - z, z - cbox[5, c], 0.0)
        gap[c] = gx * gx + gy * gy + gz * gz
    n = 0
    bound = r2
    limit = 3 * k
    for c in range(nc):
        if gap[c] > bound:
            continue
        for t in range(cstart[c], cstart[c + 1]):
            dx = cpts[0, t] - x
            dy = cpts[1, t] - y
            dz = cpts[2, t] - z
            d = dx * dx + dy * dy + dz * dz
            bd[n] = d
            bj[n] = cj[t]
            n += d <= bound  # branch-free append
        if n >= limit:
            n = select_nearest(bd, bj, key, n, k)
            bound = bd[k - 1]  # the k-th nearest so far: nothing farther can make it
    return select_nearest(bd, bj, key, n, k)


@nb.njit(cache=True, parallel=True)
def _knn_kernel(
    pts: np.ndarray, key: np.ndarray, lo: np.ndarray, hi: np.ndarray, n_leaves: int, k: int, r2: float
) -> tuple[np.ndarray, np.ndarray]:
    m = pts.shape[0]
    out_j = np.full((m, k), -1, dtype=np.int64)
    out_d = np.full((m, k), np.inf, dtype=np.float32)
    n_groups = -(-n_leaves // GROUP_LEAVES)
    threads = nb.get_num_threads()
    for c in nb.prange(threads):
        stack, cand, cbox, cstart, gap, cpts, cj, bd, bj = new_workspace(n_leaves, k)
        far = np.empty(n_leaves, dtype=np.float64)
        for g in range(c, n_groups, threads):
            nc = candidate_leaves(lo, hi, g, r2, stack, cand)
            nc, gr2 = tighten_candidates(lo, hi, m, g, cand, nc, k, r2, far)
            cpts, cj = gather_candidates(pts, lo, hi, cand, nc, cbox, cstart, cpts, cj)
            for s in range(g * GROUP_SIZE, min((g + 1) * GROUP_SIZE, m)):
                x, y, z = np.float64(pts[s, 0]), np.float64(pts[s, 1]), np.float64(pts[s, 2])
                n = nearest_of_point(x, y, z, key, nc, cbox, cstart, gap, cpts, cj, k, gr2, bd, bj)
                sort_nearest(bd, bj, key, n)
                for t in range(n):
                    out_j[s, t] = bj[t]
                    out_d[s, t] = math.sqrt(bd[t])
    return out_j, out_d


def nearest_within(xyz: np.ndarray, k: int, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """For each of the (N, 3) float32 points, its ≤ k nearest points (itself included) within ``radius``.

    Returns (N, k) int64 input indices sorted by distance (ties by index), -1 padded, and (N, k)
    float32 distances, inf padded. Exact: the same as a brute-force search.
    """
    pts = np.ascontiguousarray(xyz, dtype=np.float32).reshape(-1, 3)
    if len(pts) == 0:
        return np.empty((0, k), np.int64), np.empty((0, k), np.float32)
    index = build_index(pts)
    j_sorted, d_sorted = _knn_kernel(
        index.points, index.order, index.lo, index.hi, index.n_leaves, k, float(radius) ** 2
    )
    out_j = np.empty_like(j_sorted)
    out_d = np.empty_like(d_sorted)
    out_j[index.order] = np.where(j_sorted >= 0, index.order[np.maximum(j_sorted, 0)], -1)
    out_d[index.order] = d_sorted
    return out_j, out_d
