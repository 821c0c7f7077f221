"""What the review queue shows first: superpixel regions ranked by uncertainty, diversity and class.

The one ranking that both the server's review queue (a predict job) and ``spherelabel simulate
--strategy queue`` use, so the benchmark measures what a project's queue does:

1. candidates (``scan_candidates``): the scan's superpixels (``spherelabel.superpixels``),
   restricted to pixels nobody labelled; a segment with fewer than ``min_free`` of its pixels free
   or fewer than ``superpixels.min_area`` free pixels is dropped. Each has the mean of the
   uncertainty map (the project's review map: mutual information or predictive entropy) over its
   free pixels, its majority predicted class and a descriptor: mean class probabilities and mean
   guide features.
2. base score: mean uncertainty x class boost. The boost of predicted class c is
   ``(median_f / f_c) ** class_balance`` clipped to ``[1/max_boost, max_boost]``, ``f_c`` the share
   of free pixels predicted as c over every scan: regions of rarely predicted classes come first.
3. greedy selection: each step takes the candidate with the highest
   ``base x (1 - diversity x s)``, ``s`` its largest similarity to any region already taken
   (Gaussian kernel on descriptor distance, bandwidth the median distance among candidates), so
   ten near-identical canopy patches do not fill the queue one after another.
4. quotas: one scan takes at most ``max_scan_share`` and one predicted class at most
   ``max_class_share`` of the budget (pixels, or items for the queue); when quotas leave the budget
   unspent a second pass fills it without them. The class quota also holds along the way: while
   other classes have eligible candidates, a class already in the selection takes no region that
   would give it more than ``max_class_share`` of what is selected so far, so the head of the
   queue (what a curator sees first) spans the predicted classes instead of the one whose regions
   score highest.

A region's ``score`` is its adjusted score when taken, made non-increasing along the selection,
so sorting by score anywhere (the server's queue) keeps the selection order.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from .review import ReviewMap, ReviewRegion, region_from_mask
from .superpixels import SuperpixelParams, guide_image, superpixels
from .uncertainty import EnsembleStats


class SelectionParams(BaseModel):
    """The review queue's ranking (saved with the queue it produced)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    map: ReviewMap = Field(
        default="mutual_info", description="uncertainty map regions are scored by"
    )
    superpixels: SuperpixelParams = SuperpixelParams()
    min_free: float = Field(default=0.5, ge=0, le=1, description="share of a segment unlabelled")
    diversity: float = Field(default=0.6, ge=0, le=1, description="penalty for similar regions")
    class_balance: float = Field(default=0.5, ge=0, description="exponent of the class boost")
    max_boost: float = Field(default=4.0, ge=1)
    max_scan_share: float = Field(default=0.5, gt=0, le=1)
    max_class_share: float = Field(default=0.4, gt=0, le=1)
    items_per_scan: int = Field(default=30, ge=1, description="review queue items per scan")


@dataclass
class Candidates:
    """One scan's candidate regions.

    segments: (H, W) int32 superpixel ids over free pixels (0 = none); ids: (N,) candidate ids;
    area: (N,) free pixels; uncertainty: (N,) mean map value; majority: (N,) predicted class;
    descriptor: (N, D) float32; score_map: (H, W) float32 the uncertainty map.
    """

    scan: str
    segments: np.ndarray
    ids: np.ndarray
    area: np.ndarray
    uncertainty: np.ndarray
    majority: np.ndarray
    descriptor: np.ndarray
    score_map: np.ndarray
    pseudo_label: np.ndarray
    confidence: np.ndarray
    class_pixels: np.ndarray

    def mask(self, index: int) -> np.ndarray:
        """(H, W) bool free pixels of candidate ``index``."""
        return self.segments == self.ids[index]


@dataclass(frozen=True)
class Choice:
    """One selected region: scan index into the candidate list, candidate index, score."""

    scan: int
    index: int
    score: float


def scan_candidates(
    stats: EnsembleStats,
    cube: np.ndarray,
    *,
    free: np.ndarray | None = None,
    params: SelectionParams | None = None,
    scan: str = "",
) -> Candidates:
    """Candidate regions of one scan (module docstring, step 1).

    stats: the ensemble's outputs; cube: (C, H, W) feature channels of the scan; free: (H, W)
    bool, pixels that may be proposed (None: every pixel with a return).
    """
    params = params or SelectionParams()
    void = stats.void
    ok = ~void if free is None else free & ~void
    guide = guide_image(cube, void, stats.probs, params=params.superpixels)
    seg_all = superpixels(guide, void, params=params.superpixels)
    n = int(seg_all.max())
    total = np.bincount(seg_all.ravel(), minlength=n + 1)
    segments = np.where(ok, seg_all, 0)
    flat = segments.ravel()
    area = np.bincount(flat, minlength=n + 1)
    keep = (area >= params.superpixels.min_area) & (area >= params.min_free * np.maximum(total, 1))
    keep[0] = False
    ids = np.flatnonzero(keep)
    umap = (stats.entropy if params.map == "entropy" else stats.mutual_info).astype(np.float32)
    k = stats.num_classes
    with np.errstate(invalid="ignore", divide="ignore"):
        usum = np.bincount(flat, weights=umap.ravel(), minlength=n + 1)
        parts = [
            np.bincount(flat, weights=stats.probs[c].ravel(), minlength=n + 1) for c in range(k)
        ]
        parts += [np.bincount(flat, weights=g.ravel(), minlength=n + 1) for g in guide[:3]]
    a = np.maximum(area[ids], 1).astype(np.float64)
    desc = np.stack([p[ids] / a for p in parts], axis=1).astype(np.float32)
    votes = np.zeros((n + 1, k), dtype=np.int64)
    np.add.at(votes, (flat, stats.pseudo_label.ravel().astype(np.int64)), 1)
    class_pixels = np.bincount(stats.pseudo_label[ok].ravel(), minlength=k).astype(np.int64)
    return Candidates(
        scan=scan,
        segments=segments.astype(np.int32),
        ids=ids,
        area=area[ids].astype(np.int64),
        uncertainty=(usum[ids] / a).astype(np.float64),
        majority=votes[ids].argmax(axis=1),
        descriptor=desc,
        score_map=umap,
        pseudo_label=stats.pseudo_label,
        confidence=stats.confidence,
        class_pixels=class_pixels,
    )


def class_boost(class_pixels: np.ndarray, params: SelectionParams) -> np.ndarray:
    """(K,) boost per predicted class from the pooled predicted pixel counts (step 2)."""
    f = class_pixels.astype(np.float64) / max(int(class_pixels.sum()), 1)
    present = f > 0
    if not present.any() or params.class_balance == 0:
        return np.ones(f.shape)
    med = float(np.median(f[present]))
    boost = np.ones(f.shape)
    boost[present] = (med / f[present]) ** params.class_balance
    return np.clip(boost, 1.0 / params.max_boost, params.max_boost)


def select(
    cands: Sequence[Candidates],
    *,
    budget: int | None = None,
    max_items: int | None = None,
    params: SelectionParams | None = None,
) -> list[Choice]:
    """Greedy selection over every scan's candidates (steps 2-4): up to ``budget`` free pixels
    (the last region may overshoot; the caller trims it) or ``max_items`` regions, best first."""
    params = params or SelectionParams()
    if (budget is None) == (max_items is None):
        raise ValueError("give exactly one of budget and max_items")
    if not cands or all(c.ids.size == 0 for c in cands):
        return []
    scan_of = np.concatenate([np.full(c.ids.size, i) for i, c in enumerate(cands)])
    index_of = np.concatenate([np.arange(c.ids.size) for c in cands])
    area = np.concatenate([c.area for c in cands]).astype(np.float64)
    klass = np.concatenate([c.majority for c in cands])
    desc = np.concatenate([c.descriptor for c in cands]).astype(np.float64)
    boost = class_boost(np.sum([c.class_pixels for c in cands], axis=0), params)
    base = np.concatenate([c.uncertainty for c in cands]) * boost[klass]
    cost = area if budget is not None else np.ones_like(area)
    total = float(budget if budget is not None else max_items)  # type: ignore[arg-type]
    sigma2 = _bandwidth(desc)
    max_sim = np.zeros(base.size)
    taken = np.zeros(base.size, dtype=bool)
    used_scan = np.zeros(len(cands))
    used_class = np.zeros(int(klass.max()) + 1)
    scan_cap = params.max_scan_share * total if len(cands) > 1 else np.inf
    class_cap = params.max_class_share * total if np.unique(klass).size > 1 else np.inf
    out: list[Choice] = []
    spent = 0.0
    last = np.inf
    for quotas in (True, False):
        while spent < total:
            gain = base * (1.0 - params.diversity * max_sim)
            gain[taken] = -np.inf
            if quotas:
                gain[used_scan[scan_of] + cost > scan_cap] = -np.inf
                gain[used_class[klass] + cost > class_cap] = -np.inf
                if np.isfinite(class_cap):
                    held = used_class[klass]
                    ahead = (held > 0) & (held + cost > params.max_class_share * (spent + cost))
                    balanced = np.where(ahead, -np.inf, gain)
                    if np.isfinite(balanced.max()):
                        gain = balanced
            j = int(np.argmax(gain))
            if not np.isfinite(gain[j]):
                break
            taken[j] = True
            last = min(last, float(gain[j]))
            out.append(Choice(int(scan_of[j]), int(index_of[j]), last))
            spent += cost[j]
            used_scan[scan_of[j]] += cost[j]
            used_class[klass[j]] += cost[j]
            d2 = ((desc - desc[j]) ** 2).sum(axis=1)
            np.maximum(max_sim, np.exp(-d2 / (2.0 * sigma2)), out=max_sim)
    return out


def _bandwidth(desc: np.ndarray) -> float:
    """Median squared distance between candidate descriptors (sampled pairs), at least 1e-6."""
    n = len(desc)
    if n < 2:
        return 1.0
    rng = np.random.default_rng(0)
    i, j = rng.integers(n, size=(2, min(4096, n * n)))
    d2 = ((desc[i] - desc[j]) ** 2).sum(axis=1)
    d2 = d2[i != j]
    return max(float(np.median(d2)) if d2.size else 1.0, 1e-6)


def queue_regions(
    cands: Sequence[Candidates], *, params: SelectionParams | None = None
) -> dict[str, list[ReviewRegion]]:
    """The review queue of several scans: ``items_per_scan`` x scans regions, per scan in
    selection order (``rank`` within the scan), ``score`` comparable across scans."""
    params = params or SelectionParams()
    choices = select(cands, max_items=params.items_per_scan * len(cands), params=params)
    out: dict[str, list[ReviewRegion]] = {c.scan: [] for c in cands}
    for ch in choices:
        c = cands[ch.scan]
        region = region_from_mask(
            c.mask(ch.index),
            uncertainty=c.score_map,
            pseudo_label=c.pseudo_label,
            confidence=c.confidence,
            score=ch.score,
            scan=c.scan,
            rank=len(out[c.scan]),
        )
        out[c.scan].append(region)
    return out


def pick_masks(
    cands: Sequence[Candidates], budget: int, *, params: SelectionParams | None = None
) -> list[np.ndarray]:
    """One (H, W) bool pick per scan, ``budget`` free pixels at most in total: the selection in
    order, the last region cut to its most uncertain pixels."""
    picks = [np.zeros(c.segments.shape, dtype=bool) for c in cands]
    remaining = budget
    for ch in select(cands, budget=budget, params=params):
        c = cands[ch.scan]
        m = c.mask(ch.index)
        n = int(m.sum())
        if n > remaining:
            idx = np.flatnonzero(m)
            best = idx[np.argsort(-c.score_map.ravel()[idx], kind="stable")[:remaining]]
            m = np.zeros_like(m)
            m.flat[best] = True
            n = remaining
        picks[ch.scan] |= m
        remaining -= n
        if remaining <= 0:
            break
    return picks


def top_classes(
    cands: Sequence[Candidates], n: int = 20, *, params: SelectionParams | None = None
) -> list[int]:
    """Majority predicted class of the first ``n`` queue items (how varied the queue opens)."""
    return [
        int(cands[ch.scan].majority[ch.index]) for ch in select(cands, max_items=n, params=params)
    ]
