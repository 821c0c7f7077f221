"""Exact capped neighbourhoods: "the k nearest points within a radius" (numba kernels).

Per query group (spherelabel.neighbours) the candidate leaves are gathered once into padded
blocks of B float64 points. Per query point:

1. the leaves within the bound are listed: the box of each run of candidates sharing a parent
   group is tested first, then its leaves' boxes (dense regions have hundreds of candidates);
2. distances to their points, B at a time;
3. the points within the bound are appended without branching and, when more than k, a
   quickselect keeps the k nearest by (squared distance, key) with key = the input index, so ties
   are broken by index whatever the tiling or visiting order.

The bound is first tried at 1.3 × the previous point's squared k-th distance (Morton neighbours
are near), then at the farthest of the previous point's k nearest from this point (``reach_of``:
those k points lie within it, so it surely holds k), and only then at the group's bound. Far
fewer points are scanned and selected from; exact, since a bound is only kept when it holds k
points. Distances are float64 from the float32 coordinates.

The per-thread buffers travel as one tuple (``new_workspace``), and both kernels (this module's
``nearest_within`` and spherelabel.covariance's features) drive the same three steps:
``open_group``, ``reach_of``, ``neighbourhood``.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from .kernel_cache import ensure_fresh
from .neighbours import (
    GROUP_LEAVES,
    GROUP_SIZE,
    LEAF_SIZE,
    build_index,
    candidate_leaves,
    group_bound,
    tighten_candidates,
)

ensure_fresh()  # before a kernel is loaded from numba's cache (kernel_cache)

B = LEAF_SIZE  # points per gathered block (the leaf size; the last block is padded with +inf)
GUESS_SLACK = 1.3  # first try: 1.3 × the previous point's squared reach (~14 % farther)


@nb.njit(cache=True)
def gather_blocks(
    pts: np.ndarray,
    key: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    cand: np.ndarray,
    nc: int,
    cbox: np.ndarray,
    cpts: np.ndarray,
    ck: np.ndarray,
    rbox: np.ndarray,
    rstart: np.ndarray,
) -> int:
    """Copy candidate leaf boxes (6, nc), points (3, nc·B) and keys (nc·B) into the buffers,
    and the runs of candidates sharing a parent group: boxes rbox (6, runs), first candidate
    rstart (runs + 1). ``cand`` is ascending, so runs are contiguous. Returns the run count."""
    p2 = lo.shape[0] // 2
    m = pts.shape[0]
    runs = 0
    for c in range(nc):
        lf = cand[c]
        if c == 0 or lf // GROUP_LEAVES != cand[c - 1] // GROUP_LEAVES:
            node = (p2 + lf) // GROUP_LEAVES
            for a in range(3):
                rbox[a, runs] = lo[node, a]
                rbox[3 + a, runs] = hi[node, a]
            rstart[runs] = c
            runs += 1
        for a in range(3):
            cbox[a, c] = lo[p2 + lf, a]
            cbox[3 + a, c] = hi[p2 + lf, a]
        for u in range(B):
            t = lf * B + u
            o = c * B + u
            if t < m:
                cpts[0, o] = pts[t, 0]
                cpts[1, o] = pts[t, 1]
                cpts[2, o] = pts[t, 2]
                ck[o] = key[t]
            else:  # padding: never within any bound
                cpts[0, o] = np.inf
                cpts[1, o] = np.inf
                cpts[2, o] = np.inf
                ck[o] = -1
    rstart[runs] = nc
    return runs


@nb.njit(cache=True, inline="always")
def _less(sd: np.ndarray, so: np.ndarray, ck: np.ndarray, a: int, b: int) -> bool:
    return sd[a] < sd[b] or (sd[a] == sd[b] and ck[so[a]] < ck[so[b]])


@nb.njit(cache=True, inline="always")
def _swap(sd: np.ndarray, so: np.ndarray, a: int, b: int) -> None:
    sd[a], sd[b] = sd[b], sd[a]
    so[a], so[b] = so[b], so[a]


@nb.njit(cache=True)
def _select(sd: np.ndarray, so: np.ndarray, ck: np.ndarray, n: int, kth: int) -> None:
    """Reorder the first n entries so that entry ``kth`` (0-based) is the kth smallest by
    (distance, key) and every entry before it is smaller (Hoare quickselect; keys are unique;
    the key of entry i is ck[so[i]])."""
    left, right = 0, n - 1
    while True:
        if right <= left + 1:
            if right == left + 1 and _less(sd, so, ck, right, left):
                _swap(sd, so, left, right)
            return
        mid = (left + right) >> 1
        _swap(sd, so, mid, left + 1)
        if _less(sd, so, ck, right, left):
            _swap(sd, so, left, right)
        if _less(sd, so, ck, right, left + 1):
            _swap(sd, so, left + 1, right)
        if _less(sd, so, ck, left + 1, left):
            _swap(sd, so, left, left + 1)
        i, j = left + 1, right
        pd, pk = sd[left + 1], ck[so[left + 1]]
        while True:
            i += 1
            while sd[i] < pd or (sd[i] == pd and ck[so[i]] < pk):
                i += 1
            j -= 1
            while sd[j] > pd or (sd[j] == pd and ck[so[j]] > pk):
                j -= 1
            if j < i:
                break
            _swap(sd, so, i, j)
        _swap(sd, so, left + 1, j)
        if j >= kth:
            right = j - 1
        if j <= kth:
            left = i


@nb.njit(cache=True, inline="always")
def _box_gap(box: np.ndarray, c: int, x: float, y: float, z: float) -> float:
    gx = max(box[0, c] - x, x - box[3, c], 0.0)
    gy = max(box[1, c] - y, y - box[4, c], 0.0)
    gz = max(box[2, c] - z, z - box[5, c], 0.0)
    return gx * gx + gy * gy + gz * gz


@nb.njit(cache=True)
def _scan(
    x: float,
    y: float,
    z: float,
    runs: int,
    rbox: np.ndarray,
    rstart: np.ndarray,
    cbox: np.ndarray,
    passing: np.ndarray,
    cpts: np.ndarray,
    ck: np.ndarray,
    bound: float,
    sd: np.ndarray,
    so: np.ndarray,
) -> int:
    """(distance², block position) of the candidates within the bound of (x, y, z), in sd/so
    (their keys: ck[so], looked up only to break ties); returns their count. A run's box is
    tested first, then its leaves' (dense regions have hundreds of candidate leaves); each
    leaf's B points are appended without branching."""
    npass = 0
    for r in range(runs):
        if _box_gap(rbox, r, x, y, z) > bound:
            continue
        for c in range(rstart[r], rstart[r + 1]):
            passing[npass] = c
            npass += _box_gap(cbox, c, x, y, z) <= bound  # branch-free append
    n = 0
    for i in range(npass):
        o = passing[i] * B
        for u in range(B):
            dx = cpts[0, o + u] - x
            dy = cpts[1, o + u] - y
            dz = cpts[2, o + u] - z
            d = dx * dx + dy * dy + dz * dz
            sd[n] = d
            so[n] = o + u
            n += d <= bound
    return n


Workspace = tuple  # see new_workspace


@nb.njit(cache=True)
def new_workspace(n_leaves: int, size: int) -> Workspace:
    """The per-thread buffers of a search over a tree of ``n_leaves`` leaves: (stack, cand, far,
    cbox, rbox, rstart, passing, cpts, ck, sd, so); the point buffers hold ``size`` points
    and grow in ``open_group``."""
    return (
        np.empty(128, dtype=np.int64),
        np.empty(n_leaves, dtype=np.int64),
        np.empty(n_leaves, dtype=np.float64),
        np.empty((6, n_leaves), dtype=np.float64),
        np.empty((6, n_leaves), dtype=np.float64),
        np.empty(n_leaves + 1, dtype=np.int64),
        np.empty(n_leaves, dtype=np.int64),
        np.empty((3, size), dtype=np.float64),
        np.empty(size, dtype=np.int64),
        np.empty(size, dtype=np.float64),
        np.empty(size, dtype=np.int64),
    )


@nb.njit(cache=True)
def open_group(
    pts: np.ndarray,
    key: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    group: int,
    need: int,
    r2: float,
    ws: Workspace,
) -> tuple[Workspace, int, float]:
    """Gather the candidates of ``group`` into the workspace (grown if too small).

    Returns (workspace, number of runs, the group's squared search bound: within it each of
    its points has its ``need`` nearest, or every point within the radius)."""
    stack, cand, far, cbox, rbox, rstart, passing, cpts, ck, sd, so = ws
    m = pts.shape[0]
    gr2 = group_bound(lo, hi, m, group, need, r2)
    nc = candidate_leaves(lo, hi, group, gr2, stack, cand)
    nc, gr2 = tighten_candidates(lo, hi, m, group, cand, nc, need, gr2, far)
    if nc * B > ck.shape[0]:
        size = max(nc * B, 2 * ck.shape[0])
        cpts = np.empty((3, size), dtype=np.float64)
        ck = np.empty(size, dtype=np.int64)
        sd = np.empty(size, dtype=np.float64)
        so = np.empty(size, dtype=np.int64)
        ws = (stack, cand, far, cbox, rbox, rstart, passing, cpts, ck, sd, so)
    runs = gather_blocks(pts, key, lo, hi, cand, nc, cbox, cpts, ck, rbox, rstart)
    return ws, runs, gr2


@nb.njit(cache=True)
def reach_of(ws: Workspace, n: int, need: int, x: float, y: float, z: float) -> float:
    """An upper bound of (x, y, z)'s squared ``need``-th nearest distance from the previous
    point's neighbourhood still in so[:n] (0.0 when it has fewer than ``need``): the farthest
    of those ``need`` points from (x, y, z). Computed as ``_scan`` does, so they all pass it."""
    if n < need:
        return 0.0
    cpts, so = ws[7], ws[10]
    reach = 0.0
    for t in range(need):
        o = so[t]
        dx = cpts[0, o] - x
        dy = cpts[1, o] - y
        dz = cpts[2, o] - z
        reach = max(reach, dx * dx + dy * dy + dz * dz)
    return reach


@nb.njit(cache=True)
def neighbourhood(
    x: float,
    y: float,
    z: float,
    ws: Workspace,
    runs: int,
    bound: float,
    guess: float,
    prev: int,
    need: int,
    cap: int,
    adaptive: bool,
    k: int,
    scale: float,
    r_min: float,
    r_max: float,
) -> tuple[int, float, float]:
    """The capped neighbourhood of (x, y, z): its block positions in so[:n] (workspace ``ws``).

    ``bound`` is the group's search bound, which holds the ``need`` nearest. Two smaller bounds
    are tried first, so that far fewer leaves are scanned and candidates selected from:
    ``guess`` (1.3 × the previous point's reach; usually enough) and then ``reach_of`` the
    previous point's neighbourhood, the first ``prev`` entries of so[] (surely enough when
    ``prev >= need``). Exact whatever they are: a bound is only kept when it holds ``need``
    points. Returns (n, r_i, this point's squared ``need``-th distance or 0.0 if it has fewer).
    """
    _, _, _, cbox, rbox, rstart, passing, cpts, ck, sd, so = ws
    sure = reach_of(ws, prev, need, x, y, z)  # before so[] is overwritten
    n = -1
    if 0.0 < guess < (min(bound, sure) if sure > 0.0 else bound):
        n = _scan(x, y, z, runs, rbox, rstart, cbox, passing, cpts, ck, guess, sd, so)
        if n < need:
            n = -1
    if n < 0 and 0.0 < sure < bound:
        n = _scan(x, y, z, runs, rbox, rstart, cbox, passing, cpts, ck, sure, sd, so)
        if n < need:  # cannot happen (the same arithmetic), kept for exactness
            n = -1
    if n < 0:
        n = _scan(x, y, z, runs, rbox, rstart, cbox, passing, cpts, ck, bound, sd, so)
    if n > need:
        _select(sd, so, ck, n, need - 1)
        n = need
    reach = sd[need - 1] if n == need else 0.0
    radius = 0.0
    if adaptive:
        dk = np.inf
        if n > k:
            _select(sd, so, ck, n, k)  # entry k: the k-th neighbour (entry 0 is the point)
            dk = np.sqrt(sd[k])
        radius = min(max(scale * dk, r_min), r_max)
        rr = radius * radius
        kept = 0
        for i in range(n):
            sd[kept], so[kept] = sd[i], so[i]
            kept += sd[i] <= rr
        n = kept
        if n > cap:
            _select(sd, so, ck, n, cap - 1)
            n = cap
    return n, radius, reach


@nb.njit(cache=True, parallel=True)
def _knn_kernel(
    pts: np.ndarray,
    key: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    n_leaves: int,
    k: int,
    r2: float,
    units: int,
) -> tuple[np.ndarray, np.ndarray]:
    m = pts.shape[0]
    out_j = np.full((m, k), -1, dtype=np.int64)
    out_d = np.full((m, k), np.inf, dtype=np.float32)
    ng = -(-n_leaves // GROUP_LEAVES)
    per_unit = -(-ng // units)
    for unit in nb.prange(units):
        ws = new_workspace(n_leaves, 4096)
        reach = 0.0  # carried over from the previous group: its points are near
        for g in range(unit * per_unit, min((unit + 1) * per_unit, ng)):
            ws, runs, gr2 = open_group(pts, key, lo, hi, g, k, r2, ws)
            n = 0
            for s in range(g * GROUP_SIZE, min((g + 1) * GROUP_SIZE, m)):
                x, y, z = np.float64(pts[s, 0]), np.float64(pts[s, 1]), np.float64(pts[s, 2])
                guess = GUESS_SLACK * reach
                n, _, reach = neighbourhood(
                    x, y, z, ws, runs, gr2, guess, n, k, k, False, 0, 0.0, 0.0, 0.0
                )
                ck, sd, so = ws[8], ws[9], ws[10]
                for a in range(1, n):  # insertion sort by (distance, key): n <= k is small
                    b = a
                    while b > 0 and _less(sd, so, ck, b, b - 1):
                        _swap(sd, so, b, b - 1)
                        b -= 1
                for t in range(n):
                    out_j[s, t] = ck[so[t]]
                    out_d[s, t] = math.sqrt(sd[t])
    return out_j, out_d


def nearest_within(xyz: np.ndarray, k: int, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Each of the (N, 3) float32 points' <= k nearest points (itself included) within ``radius``.

    Returns (N, k) int64 input indices sorted by distance (ties by index), -1 padded, and (N, k)
    float32 distances, inf padded. Exact: the same as a brute-force search.
    """
    pts = np.ascontiguousarray(xyz, dtype=np.float32).reshape(-1, 3)
    if len(pts) == 0:
        return np.empty((0, k), np.int64), np.empty((0, k), np.float32)
    index = build_index(pts)
    units = max(1, min(index.n_groups, 16 * nb.get_num_threads()))
    previous = nb.set_parallel_chunksize(1)
    try:
        j_sorted, d_sorted = _knn_kernel(
            index.points,
            index.order,
            index.lo,
            index.hi,
            index.n_leaves,
            k,
            float(radius) ** 2,
            units,
        )
    finally:
        nb.set_parallel_chunksize(previous)
    out_j = np.empty_like(j_sorted)
    out_d = np.empty_like(d_sorted)
    out_j[index.order] = j_sorted
    out_d[index.order] = d_sorted
    return out_j, out_d
