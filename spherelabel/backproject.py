"""Back-projection of a 2D label mask onto the scan's points, occlusion-aware.

The paper (supplement S3, Eq. backproj_simple) gives every point the label of its pixel,
ℓ(x, y, z) = L(i, j). A pixel of a TLS scan often holds several points at very different ranges
(a branch in front of a stem, the stem in front of the ground); what the annotator saw and painted
is the nearest one, the pixel's *winner*. So here a pixel's label goes to

- the winner, and
- every other point of the pixel whose range is within
  ``range_tol_abs_m + range_tol_rel × r_winner`` of the winner's (the same surface, at a slant);

the points left out (occluded, behind the painted surface) take the majority label of their
``fill_k`` nearest *labelled* points in 3D (within ``fill_max_dist_m``). An occluded point with no
labelled point that near (seen through a gap, far behind) falls back to its pixel's label with
``unresolved="pixel"`` (default: the best guess left, right ~3/4 of the time on the synthetic
scans) or stays 255 with ``unresolved="unlabelled"``. Points outside the grid (zenith range,
r = 0) are counted and, by default, filled by the vote too; with ``outside="unlabelled"``, or
without a labelled neighbour near, they keep 255.

``back_project_naive`` is the paper's rule, kept as the baseline the benchmark compares against.
``neighbour_vote`` (the kNN majority among labelled points) is shared with ``refine``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from .errors import LabelError
from .projection import Projection
from .scan import UNLABELLED
from .vote import majority_of_hits, morton_keys

# How a point got its label (``BackProjection.how``).
HOW_WINNER = 0
"""The point is its pixel's winner."""
HOW_SAME_SURFACE = 1
"""The point is within the range tolerance of its pixel's winner."""
HOW_OCCLUDED_FILLED = 2
"""The point is behind the winner; its label is the vote of its labelled 3D neighbours."""
HOW_OUTSIDE_FILLED = 3
"""The point is outside the grid; its label is the vote of its labelled 3D neighbours."""
HOW_PIXEL_FALLBACK = 4
"""The point is behind the winner, no labelled point is near: it kept its pixel's label."""
HOW_NONE = 255
"""No label: unlabelled pixel, outside the grid with ``outside="unlabelled"``, or no labelled
neighbour within ``fill_max_dist_m`` (and no pixel fallback)."""


class BackprojectParams(BaseModel):
    """Occlusion tolerance and neighbour filling (copied next to every back-projected artefact)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    range_tol_abs_m: float = Field(default=0.10, ge=0, description="absolute range tolerance (m)")
    range_tol_rel: float = Field(
        default=0.02, ge=0, description="range tolerance as a share of r_winner"
    )
    fill_k: int = Field(
        default=10, ge=1, le=256, description="labelled neighbours voting for a left-out point"
    )
    fill_max_dist_m: float = Field(
        default=1.0, gt=0, description="neighbours farther than this do not vote"
    )
    outside: Literal["neighbour", "unlabelled"] = Field(
        default="neighbour", description="points outside the grid: neighbour vote, or keep 255"
    )
    unresolved: Literal["pixel", "unlabelled"] = Field(
        default="pixel",
        description="occluded points without a labelled neighbour: pixel label, or 255",
    )


@dataclass
class BackProjection:
    """Per-point labels from a mask, and how each point got its label.

    Attributes:
        labels: (N,) uint8 class ids; 255 = no label.
        how: (N,) uint8, one of the ``HOW_*`` codes.
        params: the parameters used.
    """

    labels: np.ndarray
    how: np.ndarray
    params: BackprojectParams = field(default_factory=lambda: BackprojectParams())

    def counts(self) -> dict[str, int]:
        """Points per way of labelling (what reports and the benchmark show)."""
        names = {
            HOW_WINNER: "winner",
            HOW_SAME_SURFACE: "same_surface",
            HOW_OCCLUDED_FILLED: "occluded_filled",
            HOW_OUTSIDE_FILLED: "outside_filled",
            HOW_PIXEL_FALLBACK: "pixel_fallback",
            HOW_NONE: "unlabelled",
        }
        return {name: int(np.count_nonzero(self.how == code)) for code, name in names.items()}


_CHUNK = 131_072  # query points per kd-tree call: bounds its (chunk, k) index/distance arrays


def spatial_order(xyz: np.ndarray, bits: int = 10) -> np.ndarray:
    """(N,) int64 permutation putting (N, 3) points in Morton (Z-curve) order of a 2^bits grid.

    kd-tree build and queries on spatially sorted points are several times faster (cache locality)
    than on points in arbitrary order.
    """
    if len(xyz) == 0:
        return np.zeros(0, dtype=np.int64)
    lo = np.nanmin(xyz, axis=0)
    span = np.maximum(np.nanmax(xyz, axis=0) - lo, 1e-9)
    cells = np.nan_to_num((xyz - lo) / span * ((1 << bits) - 1)).astype(np.uint64)
    return np.argsort(morton_keys(cells, bits), kind="stable")


def neighbour_vote(
    donor_xyz: np.ndarray,
    donor_labels: np.ndarray,
    query_xyz: np.ndarray,
    *,
    k: int,
    max_dist: float = np.inf,
    query_donor: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Majority label among the ``k`` nearest donors of each query point (pykdtree + a kernel).

    Args:
        donor_xyz: (D, 3) float32 labelled points.
        donor_labels: (D,) uint8 their labels; 255 entries never vote.
        query_xyz: (M, 3) float32 points to vote for; passing ``donor_xyz`` itself (the same
            object) reuses the donors' spatial order and sorted copy for the queries.
        k: neighbours per query.
        max_dist: donors farther than this (m) do not vote.
        query_donor: (M,) int64 donor index of each query point, -1 if it is not a donor; when
            given, a point never votes for itself (k other neighbours vote, Eq. knn: j ≠ i).

    Returns:
        label (M,) uint8 (255 where nobody voted; ties go to the lower class id),
        share (M,) float32 winning votes / votes cast (0 where nobody voted),
        votes (M,) int32 votes cast.
    """
    from pykdtree.kdtree import KDTree

    m = len(query_xyz)
    label = np.full(m, 255, dtype=np.uint8)
    share = np.zeros(m, dtype=np.float32)
    votes = np.zeros(m, dtype=np.int32)
    n_donors = len(donor_xyz)
    if m == 0 or n_donors == 0:
        return label, share, votes
    order = spatial_order(donor_xyz)
    tree_xyz = np.ascontiguousarray(donor_xyz[order], dtype=np.float32)
    tree = KDTree(tree_xyz)
    # labels by tree index; index n_donors (pykdtree's "no neighbour") maps to 255
    tree_labels = np.append(np.asarray(donor_labels, dtype=np.uint8)[order], np.uint8(255))
    tree_of_donor = np.empty(n_donors, dtype=np.int64)
    tree_of_donor[order] = np.arange(n_donors)
    k_query = min(k + (query_donor is not None), n_donors)
    bound = None if not np.isfinite(max_dist) else float(max_dist)
    same = query_xyz is donor_xyz
    q_order = order if same else spatial_order(query_xyz)
    q_xyz = tree_xyz if same else np.ascontiguousarray(query_xyz[q_order], dtype=np.float32)
    if query_donor is None:
        self_tree = np.full(m, -1, dtype=np.int64)
    else:
        own = np.asarray(query_donor, dtype=np.int64)[q_order]
        self_tree = np.where(own >= 0, tree_of_donor[np.maximum(own, 0)], -1)
    drop_last = k_query > k  # rows whose own point was not among the hits drop their farthest
    for start in range(0, m, _CHUNK):
        stop = min(start + _CHUNK, m)
        # squared distances: no square root of distances that are not used (same bound)
        _, idx = tree.query(
            q_xyz[start:stop], k=k_query, distance_upper_bound=bound, sqr_dists=True
        )
        best_label, best, cast = majority_of_hits(
            idx.reshape(stop - start, k_query), tree_labels, self_tree[start:stop], drop_last
        )
        sel = q_order[start:stop]
        label[sel] = best_label
        votes[sel] = cast
        share[sel] = np.where(cast > 0, best / np.maximum(cast, 1), 0.0)
    return label, share, votes


def _check_mask(mask: np.ndarray, proj: Projection) -> np.ndarray:
    mask = np.asarray(mask)
    if mask.shape != proj.shape:
        raise LabelError(
            f"label mask is {mask.shape[0]}×{mask.shape[1]} but the grid is "
            f"{proj.shape[0]}×{proj.shape[1]}",
            hint="project the scan with the grid the mask was painted on",
        )
    if mask.dtype != np.uint8:
        if mask.size and (mask.min() < 0 or mask.max() > 255):
            raise LabelError("label mask values must be 0..255")
        mask = mask.astype(np.uint8)
    return mask


def pixel_labels(mask: np.ndarray, proj: Projection) -> np.ndarray:
    """(N,) uint8 label of each point's pixel; 255 for points outside the grid."""
    mask = _check_mask(mask, proj)
    out = np.full(len(proj.inside), UNLABELLED, dtype=np.uint8)
    row, col = proj.pixel[proj.inside, 0], proj.pixel[proj.inside, 1]
    out[proj.inside] = mask[row, col]
    return out


def back_project_naive(mask: np.ndarray, proj: Projection) -> np.ndarray:
    """The paper's rule: every point of a pixel gets the pixel's label; outside points 255.

    Args:
        mask: (H, W) uint8 label mask on ``proj``'s grid (255 = unlabelled pixel).
        proj: the scan's projection.

    Returns:
        (N,) uint8 labels.
    """
    return pixel_labels(mask, proj)


def same_surface(proj: Projection, params: BackprojectParams) -> np.ndarray:
    """(N,) bool: the point is inside and within the range tolerance of its pixel's winner."""
    inside = proj.inside
    r_win = np.zeros(len(inside), dtype=np.float32)
    r_win[inside] = proj.winner_range[proj.pixel[inside, 0], proj.pixel[inside, 1]]
    tol = params.range_tol_abs_m + params.range_tol_rel * r_win
    with np.errstate(invalid="ignore"):
        return inside & (np.abs(proj.range_m - r_win) <= tol)


def back_project(
    mask: np.ndarray,
    proj: Projection,
    xyz: np.ndarray,
    params: BackprojectParams | None = None,
) -> BackProjection:
    """Occlusion-aware back-projection (see the module docstring).

    Args:
        mask: (H, W) uint8 label mask on ``proj``'s grid; 255 = unlabelled pixel.
        proj: projection of the same points.
        xyz: (N, 3) float32 points (any rigid frame; the scanner frame is what ``proj`` used).
        params: tolerances and filling; default BackprojectParams().

    Returns:
        BackProjection with labels (N,) uint8 (255 = none) and how (N,) uint8.
    """
    params = params or BackprojectParams()
    xyz = np.ascontiguousarray(xyz, dtype=np.float32)
    if len(xyz) != len(proj.inside):
        raise LabelError(f"{len(xyz)} points but the projection has {len(proj.inside)}")
    from_pixel = pixel_labels(mask, proj)
    direct = same_surface(proj, params)
    labels = np.full(len(xyz), UNLABELLED, dtype=np.uint8)
    how = np.full(len(xyz), HOW_NONE, dtype=np.uint8)
    labels[direct] = from_pixel[direct]
    how[direct] = HOW_SAME_SURFACE
    winners = proj.winner[proj.winner >= 0]
    how[winners] = HOW_WINNER
    how[labels == UNLABELLED] = HOW_NONE  # unlabelled pixels give no label

    fill = proj.inside & ~direct
    if params.outside == "neighbour":
        fill |= ~proj.inside
    donors = labels != UNLABELLED
    targets = np.flatnonzero(fill)
    if targets.size and np.any(donors):
        voted, _, _ = neighbour_vote(
            xyz[donors],
            labels[donors],
            xyz[targets],
            k=params.fill_k,
            max_dist=params.fill_max_dist_m,
        )
        labels[targets] = voted
        got = voted != UNLABELLED
        code = np.where(proj.inside[targets], HOW_OCCLUDED_FILLED, HOW_OUTSIDE_FILLED)
        how[targets[got]] = code[got]
    if params.unresolved == "pixel":
        left = proj.inside & (how == HOW_NONE) & (from_pixel != UNLABELLED)
        labels[left] = from_pixel[left]
        how[left] = HOW_PIXEL_FALLBACK
    return BackProjection(labels=labels, how=how, params=params)
