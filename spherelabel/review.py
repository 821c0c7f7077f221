"""Review regions: connected areas of high epistemic uncertainty for the curators' queue.

Pipeline on one scan's (H, W) mutual-information map:
1. candidates: pixels that are valid (not void), not verified by a person and have MI > 0, with MI
   >= ``threshold`` if given, else within the top ``top_fraction`` of MI over the valid,
   non-verified pixels (the quantile is taken over those pixels only);
2. morphological opening (drops speckle, e.g. one-pixel class-boundary lines) then closing (fills
   pinholes and bridges narrow gaps), with a configurable structuring element; the sphere is
   periodic in azimuth so both wrap around columns 0 and W-1, and the result is re-restricted to
   the valid, non-verified pixels (closing may add pixels below the threshold: a region is
   reviewed as a whole, and its mean MI counts them);
3. connected components (4- or 8-connectivity) merged across the azimuth seam: a component touching
   column 0 and one touching column W-1 in adjacent rows are one region;
4. regions smaller than ``min_area`` pixels are dropped; the rest are scored and ranked.

Score (``ReviewParams.score``):
- ``"mean_sqrt_area"`` (default): mean MI x sqrt(area). Mean MI says how strongly the members
  disagree; sqrt(area) grows like the region's extent, a proxy for the work of correcting it
  (strokes along its outline). A 4x larger region must be half as uncertain to rank the same, so
  neither tiny hot spots nor vast lukewarm canopy swamp the queue.
- ``"sum"``: mean MI x area = total MI, the additive BALD acquisition (expected information gain
  of labelling the whole region); favours large regions.
- ``"mean"``: mean MI alone; favours intense regions whatever their size.

Areas are pixel counts on the equirectangular grid (a pixel's solid angle shrinks towards the
zenith; the score does not correct for it).

Bounding boxes use half-open intervals ``[row_start, row_stop)`` and ``[col_start, col_stop)``.
A box that crosses the azimuth seam has ``col_start > col_stop`` and covers columns
``col_start..W-1`` then ``0..col_stop-1``; a region covering every column has (0, W).
"""

from __future__ import annotations

import base64
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from .uncertainty import EnsembleStats

Score = Literal["mean_sqrt_area", "sum", "mean"]
ReviewMap = Literal["mutual_info", "entropy"]
"""The map regions are cut from: the ensemble's mutual information (epistemic: the members
disagree; the paper's choice) or its predictive entropy (epistemic plus aleatoric: also where
they agree on being unsure). Fields named ``*_mi`` hold the chosen map's values."""

_SCALAR_FIELDS = (
    "scan",
    "rank",
    "score",
    "area",
    "mean_mi",
    "max_mi",
    "majority_class",
    "majority_fraction",
    "mean_confidence",
    "row_start",
    "row_stop",
    "col_start",
    "col_stop",
    "grid_width",
)


class ReviewParams(BaseModel):
    """How review regions are cut out of an uncertainty map; saved with the queue it produced."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    map: ReviewMap = Field(default="mutual_info", description="ReviewMap: the uncertainty map used")
    threshold: float | None = Field(
        default=None,
        ge=0.0,
        description="absolute MI threshold (map's units); wins over top_fraction",
    )
    top_fraction: float = Field(
        default=0.05, gt=0.0, le=1.0, description="fraction of valid, non-verified pixels kept"
    )
    structure: Literal["square", "cross", "disk"] = "square"
    open_radius: int = Field(default=1, ge=0, le=16, description="0 skips the opening")
    close_radius: int = Field(default=2, ge=0, le=16, description="0 skips the closing")
    connectivity: Literal[4, 8] = 8
    min_area: int = Field(default=50, ge=1, description="pixels")
    score: Score = "mean_sqrt_area"
    max_regions: int | None = Field(default=None, ge=1, description="keep the best N per scan")


@dataclass(frozen=True)
class ReviewRegion:
    """One ranked region of one scan.

    rank: 0 = best within its scan (``rank_across`` keeps it). mask: (row_stop - row_start, width)
    bool crop of the region inside its box, columns in order from ``col_start`` (across the seam
    when the box wraps); ``width`` is the box's column count. majority_class: most frequent
    pseudo-label in the region, ``majority_fraction`` its share.
    """

    scan: str | None
    rank: int
    score: float
    area: int
    mean_mi: float
    max_mi: float
    majority_class: int
    majority_fraction: float
    mean_confidence: float
    row_start: int
    row_stop: int
    col_start: int
    col_stop: int
    grid_width: int
    mask: np.ndarray

    @property
    def width(self) -> int:
        if self.col_start < self.col_stop:
            return self.col_stop - self.col_start
        return self.grid_width - self.col_start + self.col_stop

    @property
    def wraps(self) -> bool:
        return self.col_start > self.col_stop

    def columns(self) -> np.ndarray:
        """(width,) int64 grid columns of the box, left to right."""
        return (self.col_start + np.arange(self.width)) % self.grid_width

    def full_mask(self, height: int) -> np.ndarray:
        """(height, grid_width) bool: the region painted back onto its scan's grid."""
        out = np.zeros((height, self.grid_width), dtype=bool)
        out[self.row_start : self.row_stop, self.columns()] = self.mask
        return out

    def to_dict(self) -> dict[str, object]:
        """JSON-ready; the mask crop as packed bits, row-major, base64 (shape in ``mask_shape``)."""
        out: dict[str, object] = {k: getattr(self, k) for k in _SCALAR_FIELDS}
        out["mask_shape"] = list(self.mask.shape)
        out["mask_bits"] = base64.b64encode(np.packbits(self.mask, axis=None).tobytes()).decode()
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, object]) -> ReviewRegion:
        fields = {k: v for k, v in data.items() if k not in ("mask_shape", "mask_bits")}
        shape = tuple(int(s) for s in data["mask_shape"])  # type: ignore[attr-defined]
        bits = np.frombuffer(base64.b64decode(str(data["mask_bits"])), dtype=np.uint8)
        mask = np.unpackbits(bits, count=math.prod(shape)).astype(bool).reshape(shape)
        return cls(mask=mask, **fields)  # type: ignore[arg-type]


def _structure(kind: str, radius: int) -> np.ndarray:
    yy, xx = np.mgrid[-radius : radius + 1, -radius : radius + 1]
    if kind == "square":
        return np.ones(yy.shape, dtype=bool)
    if kind == "cross":
        return (yy == 0) | (xx == 0)
    return yy**2 + xx**2 <= radius**2 + radius  # "disk": +radius rounds the rim outwards


def _clean(selected: np.ndarray, params: ReviewParams) -> np.ndarray:
    """Opening then closing as min/max filters. Columns are padded by wrapping (the sphere is
    periodic in azimuth) far enough for both operations, then cropped; rows extend the edge row
    ("nearest"), so a region touching the top or bottom of the grid is neither cut nor grown."""
    pad = 2 * (params.open_radius + params.close_radius)
    if pad == 0:
        return selected
    work = np.pad(selected.view(np.uint8), ((0, 0), (pad, pad)), mode="wrap")
    if params.open_radius:
        fp = _structure(params.structure, params.open_radius)
        work = ndimage.minimum_filter(work, footprint=fp, mode="nearest")
        work = ndimage.maximum_filter(work, footprint=fp, mode="nearest")
    if params.close_radius:
        fp = _structure(params.structure, params.close_radius)
        work = ndimage.maximum_filter(work, footprint=fp, mode="nearest")
        work = ndimage.minimum_filter(work, footprint=fp, mode="nearest")
    return work[:, pad:-pad].astype(bool)


def _label_periodic(mask: np.ndarray, connectivity: int) -> tuple[np.ndarray, int]:
    """Connected components with columns 0 and W-1 adjacent; labels 1..n, 0 = background."""
    structure = ndimage.generate_binary_structure(2, 1 if connectivity == 4 else 2)
    labels, n = ndimage.label(mask, structure=structure)
    if n == 0 or mask.shape[1] < 2:
        return labels, n
    left, right = labels[:, 0], labels[:, -1]
    pairs = [(left, right)]
    if connectivity == 8:
        pairs += [(left[1:], right[:-1]), (left[:-1], right[1:])]
    a = np.concatenate([p[0] for p in pairs])
    b = np.concatenate([p[1] for p in pairs])
    both = (a > 0) & (b > 0)
    if not both.any():
        return labels, n
    graph = coo_matrix((np.ones(int(both.sum())), (a[both], b[both])), shape=(n + 1, n + 1))
    _, component = connected_components(graph, directed=False)
    # renumber: background stays 0, merged labels become 1..m
    _, lookup = np.unique(component[1:], return_inverse=True)
    lookup = np.concatenate([[0], lookup + 1])
    return lookup[labels], int(lookup.max())


def _column_span(occupied: np.ndarray) -> tuple[int, int]:
    """Smallest circular [start, stop) covering the occupied columns: skip the widest empty gap.

    A tie prefers the gap across the seam, so a box only wraps when that is strictly tighter.
    """
    w = occupied.size
    idx = np.flatnonzero(occupied)
    if idx.size == w:
        return 0, w
    gaps = np.concatenate([[idx[0] + w - idx[-1]], np.diff(idx)])
    j = int(np.argmax(gaps))
    if j == 0:
        return int(idx[0]), int(idx[-1]) + 1
    return int(idx[j]), int(idx[j - 1]) + 1


def _score(mean_mi: float, area: int, kind: Score) -> float:
    if kind == "mean_sqrt_area":
        return mean_mi * math.sqrt(area)
    if kind == "sum":
        return mean_mi * area
    return mean_mi


def review_regions(
    mi: np.ndarray,
    *,
    pseudo_label: np.ndarray,
    confidence: np.ndarray,
    void: np.ndarray | None = None,
    verified: np.ndarray | None = None,
    params: ReviewParams | None = None,
    scan: str | None = None,
) -> list[ReviewRegion]:
    """Ranked review regions of one scan, best first.

    mi: (H, W) float mutual information (or any uncertainty map; thresholds are in its units).
    pseudo_label: (H, W) uint8; confidence: (H, W) float; void: (H, W) bool, True = no point;
    verified: (H, W) bool, True = a person has checked the pixel (never proposed again).
    """
    params = params or ReviewParams()
    h, w = mi.shape
    shaped = {"pseudo_label": pseudo_label, "confidence": confidence, "void": void}
    for name, arr in {**shaped, "verified": verified}.items():
        if arr is not None and arr.shape != (h, w):
            raise ValueError(f"{name} has shape {arr.shape}, expected {(h, w)}")
    domain = np.isfinite(mi)
    if void is not None:
        domain &= ~void
    if verified is not None:
        domain &= ~verified
    if not domain.any():
        return []
    if params.threshold is not None:
        threshold = params.threshold
    else:
        threshold = float(np.quantile(mi[domain], 1.0 - params.top_fraction))
    selected = domain & (mi > 0) & (mi >= threshold)
    selected = _clean(selected, params) & domain
    labels, n = _label_periodic(selected, params.connectivity)
    if n == 0:
        return []

    flat = labels.ravel()
    values = np.where(selected, mi, 0.0).ravel()
    area = np.bincount(flat, minlength=n + 1)
    mi_sum = np.bincount(flat, weights=values, minlength=n + 1)
    conf_sum = np.bincount(flat, weights=confidence.ravel(), minlength=n + 1)
    boxes = ndimage.find_objects(labels)

    regions = []
    for lab in np.flatnonzero(area >= params.min_area):
        if lab == 0:
            continue
        rows, cols = boxes[lab - 1]
        crop = labels[rows, cols] == lab
        full_cols = np.zeros(w, dtype=bool)
        full_cols[cols] = crop.any(axis=0)
        col_start, col_stop = _column_span(full_cols)
        span = (col_start + np.arange((col_stop - col_start) % w or w)) % w
        in_region = labels[rows][:, span] == lab
        classes = np.bincount(pseudo_label[rows, cols][crop], minlength=1)
        a = int(area[lab])
        mean_mi = float(mi_sum[lab] / a)
        regions.append(
            ReviewRegion(
                scan=scan,
                rank=-1,
                score=_score(mean_mi, a, params.score),
                area=a,
                mean_mi=mean_mi,
                max_mi=float(mi[rows, cols][crop].max()),
                majority_class=int(classes.argmax()),
                majority_fraction=float(classes.max() / a),
                mean_confidence=float(conf_sum[lab] / a),
                row_start=rows.start,
                row_stop=rows.stop,
                col_start=col_start,
                col_stop=col_stop,
                grid_width=w,
                mask=in_region,
            )
        )
    regions.sort(key=lambda r: (-r.score, r.row_start, r.col_start))
    if params.max_regions is not None:
        regions = regions[: params.max_regions]
    return [replace(r, rank=i) for i, r in enumerate(regions)]


def review_stats(
    stats: EnsembleStats,
    *,
    verified: np.ndarray | None = None,
    params: ReviewParams | None = None,
    scan: str | None = None,
) -> list[ReviewRegion]:
    """``review_regions`` on an ensemble's ``params.map`` (mutual information by default),
    pseudo-labels and void mask."""
    params = params or ReviewParams()
    return review_regions(
        stats.entropy if params.map == "entropy" else stats.mutual_info,
        pseudo_label=stats.pseudo_label,
        confidence=stats.confidence,
        void=stats.void,
        verified=verified,
        params=params,
        scan=scan,
    )


def rank_across(
    items_by_scan: Mapping[str, Sequence[ReviewRegion]], *, limit: int | None = None
) -> list[ReviewRegion]:
    """Project-wide queue: every scan's regions by decreasing score (ties: scan name, then the
    scan's own rank), each tagged with its scan name; ``limit`` keeps the first N."""
    merged = [replace(r, scan=name) for name, regions in items_by_scan.items() for r in regions]
    merged.sort(key=lambda r: (-r.score, str(r.scan), r.rank))
    return merged if limit is None else merged[:limit]


def region_from_mask(
    full: np.ndarray,
    *,
    uncertainty: np.ndarray,
    pseudo_label: np.ndarray,
    confidence: np.ndarray,
    score: float,
    scan: str | None = None,
    rank: int = -1,
) -> ReviewRegion:
    """A ``ReviewRegion`` of the (H, W) bool ``full`` mask (not empty), its box wrapping the seam
    when that is tighter; ``uncertainty`` (H, W) float fills ``mean_mi``/``max_mi``."""
    h, w = full.shape
    rows = np.flatnonzero(full.any(axis=1))
    col_start, col_stop = _column_span(np.asarray(full.any(axis=0)))
    span = (col_start + np.arange((col_stop - col_start) % w or w)) % w
    r0, r1 = int(rows[0]), int(rows[-1]) + 1
    classes = np.bincount(pseudo_label[full], minlength=1)
    a = int(full.sum())
    return ReviewRegion(
        scan=scan,
        rank=rank,
        score=float(score),
        area=a,
        mean_mi=float(uncertainty[full].mean()),
        max_mi=float(uncertainty[full].max()),
        majority_class=int(classes.argmax()),
        majority_fraction=float(classes.max() / a),
        mean_confidence=float(confidence[full].mean()),
        row_start=r0,
        row_stop=r1,
        col_start=col_start,
        col_stop=col_stop,
        grid_width=w,
        mask=full[r0:r1][:, span],
    )
