"""Kernels of the kNN vote (spherelabel.backproject.neighbour_vote, shared by refine).

``morton_keys``: the Z-curve keys the points are sorted by before the kd-tree is built and
queried (one pass instead of numpy's 3 × bits array passes).

``majority_of_hits``: one pass over the (M, K) neighbour indices a kd-tree query returns. Per
row, the labels of the hits are counted in a 256-slot table (only the touched slots are reset),
so no (M, K) label or mask temporaries are made and nothing is looped over per class. A row's own
point (the query is a donor) does not vote; when it was not among the K hits, the row's last
(farthest) hit is dropped, so k = K − 1 others vote either way (Eq. knn: j ≠ i).
"""

from __future__ import annotations

import numba as nb
import numpy as np

from .kernel_cache import ensure_fresh

ensure_fresh()  # before a kernel is loaded from numba's cache (kernel_cache)

_BLOCK = 4096  # rows per parallel work item (one count table each)


@nb.njit(cache=True, parallel=True)
def morton_keys(cells: np.ndarray, bits: int) -> np.ndarray:
    """(N,) uint64 Z-curve keys of (N, 3) uint64 grid cells: bit b of axis a goes to bit 3b + a."""
    n = cells.shape[0]
    key = np.zeros(n, dtype=np.uint64)
    for i in nb.prange(n):
        v = np.uint64(0)
        for b in range(bits):
            for axis in range(3):
                bit = (cells[i, axis] >> np.uint64(b)) & np.uint64(1)
                v |= bit << np.uint64(3 * b + axis)
        key[i] = v
    return key


@nb.njit(cache=True, parallel=True)
def majority_of_hits(
    idx: np.ndarray, tree_labels: np.ndarray, self_tree: np.ndarray, drop_last: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Majority label of each row's hits.

    Args:
        idx: (M, K) uint32 (or any integer) tree indices of each query's hits, nearest first;
            the tree size D means "no neighbour" (pykdtree's convention).
        tree_labels: (D + 1,) uint8 label by tree index; 255 (and the last entry, 255) never vote.
        self_tree: (M,) int64 tree index of each query's own point, -1 if it is not a donor.
        drop_last: when a row's own point is not among its hits, its last hit does not vote.

    Returns:
        label (M,) uint8 the majority (ties to the lower class id; 255: nobody voted),
        best (M,) int32 its votes, cast (M,) int32 the votes cast.
    """
    m, kq = idx.shape
    label = np.full(m, 255, dtype=np.uint8)
    best = np.zeros(m, dtype=np.int32)
    cast = np.zeros(m, dtype=np.int32)
    for block in nb.prange(-(-m // _BLOCK)):
        counts = np.zeros(256, dtype=np.int32)  # all zero again after each row
        for row in range(block * _BLOCK, min((block + 1) * _BLOCK, m)):
            own = self_tree[row]
            end = kq
            if drop_last:
                end = kq - 1
                for t in range(kq):
                    if idx[row, t] == own:
                        end = kq
            n = 0
            for t in range(end):
                j = idx[row, t]
                if j != own and tree_labels[j] != 255:
                    counts[tree_labels[j]] += 1
                    n += 1
            b = 0
            lab = 255
            for t in range(end):  # the best count; ties to the lower class id
                j = idx[row, t]
                if j != own and tree_labels[j] != 255:
                    c = tree_labels[j]
                    v = counts[c]
                    if v > b or (v == b and c < lab):
                        b = v
                        lab = c
            for t in range(end):
                counts[tree_labels[idx[row, t]]] = 0
            label[row] = lab
            best[row] = b
            cast[row] = n
    return label, best, cast


def warm_up() -> None:
    """Compile (or load from the cache) both kernels for the dtypes the vote passes them: what
    setup and the image build run, so that a first back-projection or refine does not compile."""
    from .backproject import neighbour_vote

    pts = np.random.default_rng(0).random((64, 3)).astype(np.float32)
    neighbour_vote(pts, np.zeros(64, np.uint8), pts, k=4, query_donor=np.arange(64))
