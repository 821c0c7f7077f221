"""Superpixels of a spherical feature image: the annotatable regions of the review queue.

A region a curator corrects should follow what is in the scan (a stem, a patch of roots), not the
outline of a thresholded uncertainty map. SLIC (scikit-image) clusters pixels in feature and image
space into compact segments of about ``area`` pixels that hug feature edges.

The sphere is periodic in azimuth: the image is padded cyclically by ``pad`` columns on both sides
before clustering, so segments near the seam see their true neighbours; the padding is cropped and
a segment that crosses the seam (it continues from the last column into the right padding) is
merged with the segment that holds the first column's pixel in the same row.

The guide image (``guide_image``) is the scan's features reduced to three principal components
(whatever the stack) plus the ensemble's class probabilities, so segments also follow predicted
class boundaries: a region shown for review mostly holds one predicted class.
"""

from __future__ import annotations

import numpy as np
from pydantic import BaseModel, ConfigDict, Field
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components


class SuperpixelParams(BaseModel):
    """How a scan is cut into superpixels (saved with the queue they produced)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    segments: int = Field(
        default=1000, ge=1, description="target segments per scan (valid pixels / segments = area)"
    )
    min_area: int = Field(default=8, ge=1, description="smallest segment kept (pixels)")
    compactness: float = Field(default=0.3, gt=0, description="SLIC: space against feature weight")
    probability_weight: float = Field(
        default=1.0, ge=0, description="weight of the class probabilities in the guide image"
    )
    components: int = Field(default=3, ge=1, le=16, description="feature principal components")
    pad: int | None = Field(default=None, ge=0, description="wrap padding, None: 2 segment sides")


def _robust(values: np.ndarray) -> np.ndarray:
    """Columns of (N, C) scaled to about [0, 1] by their 2nd and 98th percentiles."""
    lo, hi = np.percentile(values, [2, 98], axis=0)
    span = np.where(hi - lo > 1e-12, hi - lo, 1.0)
    return np.clip((values - lo) / span, -0.5, 1.5)


def guide_image(
    cube: np.ndarray,
    void: np.ndarray,
    probs: np.ndarray | None = None,
    *,
    params: SuperpixelParams | None = None,
) -> np.ndarray:
    """(G, H, W) float32 image that superpixels are cut from; 0 where ``void``.

    cube: (C, H, W) float feature channels (any stack, not normalised; NaN allowed).
    void: (H, W) bool, True where the pixel has no return.
    probs: (K, H, W) float ensemble probabilities or None (features only).
    """
    params = params or SuperpixelParams()
    c, h, w = cube.shape
    valid = ~void
    out = []
    if valid.any():
        x = np.nan_to_num(cube[:, valid].T.astype(np.float64))
        x = _robust(x)
        x -= x.mean(axis=0)
        rng = np.random.default_rng(0)
        sub = x[rng.choice(len(x), size=min(len(x), 20000), replace=False)]
        _, sv, vt = np.linalg.svd(sub, full_matrices=False)
        k = min(params.components, c)
        z = x @ vt[:k].T
        z /= max(float(sv[0]) / np.sqrt(len(sub)), 1e-12) * 4.0  # first component's sd -> 0.25
        feat = np.zeros((k, h, w), dtype=np.float32)
        feat[:, valid] = z.T
        out.append(feat)
    if probs is not None and params.probability_weight > 0:
        p = np.where(valid, probs, 0.0).astype(np.float32) * np.float32(params.probability_weight)
        out.append(p)
    if not out:
        return np.zeros((1, h, w), dtype=np.float32)
    return np.concatenate(out).astype(np.float32)


def superpixels(
    guide: np.ndarray, void: np.ndarray, *, params: SuperpixelParams | None = None
) -> np.ndarray:
    """(H, W) int32 segment ids 1..n (0 = void or dropped), wrapping around the azimuth seam.

    guide: (G, H, W) float image (``guide_image``); void: (H, W) bool, True = no return.
    """
    from skimage.segmentation import slic

    params = params or SuperpixelParams()
    _, h, w = guide.shape
    valid = ~void
    n_valid = int(valid.sum())
    if n_valid == 0:
        return np.zeros((h, w), dtype=np.int32)
    side = max(2, int(round(np.sqrt(n_valid / params.segments))))
    pad = min(w, 2 * side if params.pad is None else params.pad)
    padded = np.concatenate([guide[:, :, w - pad :], guide, guide[:, :, :pad]], axis=2)
    pmask = np.concatenate([valid[:, w - pad :], valid, valid[:, :pad]], axis=1)
    segments = max(1, int(round(params.segments * (w + 2 * pad) / w)))
    labels = slic(
        np.moveaxis(padded, 0, -1).astype(np.float64),
        n_segments=segments,
        compactness=params.compactness,
        channel_axis=-1,
        mask=pmask,
        start_label=1,
        enforce_connectivity=True,
    ).astype(np.int64)
    core = labels[:, pad : pad + w]
    if pad > 0:
        # a segment crossing the seam: same id in the last column and the right padding's first
        last, beyond = labels[:, pad + w - 1], labels[:, pad + w]
        first = core[:, 0]
        across = (last > 0) & (last == beyond) & (first > 0)
        core = _merge(core, last[across], first[across])
    return _compact(core, params.min_area)


def _merge(labels: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Labels with each pair (a_i, b_i) joined into one id (connected components of the pairs)."""
    if a.size == 0:
        return labels
    n = int(labels.max()) + 1
    graph = coo_matrix((np.ones(a.size), (a, b)), shape=(n, n))
    _, comp = connected_components(graph, directed=False)
    comp = comp + 1
    comp[0] = 0  # background stays 0
    return comp[labels]


def _compact(labels: np.ndarray, min_area: int) -> np.ndarray:
    """Renumber to 1..n, dropping segments under ``min_area`` pixels (they become 0)."""
    area = np.bincount(labels.ravel())
    keep = area >= min_area
    keep[0] = False
    lookup = np.zeros(area.size, dtype=np.int32)
    lookup[keep] = np.arange(1, int(keep.sum()) + 1, dtype=np.int32)
    return lookup[labels]
