"""A simulated annotator: selection strategies pick pixels, an oracle labels them from ground truth.

The annotation benchmark (``spherelabel simulate``) replays the curator's loop on scans whose
ground truth is known. Each round a strategy chooses up to ``budget`` pixels over a pool of scans
and the oracle copies the ground truth onto exactly those pixels (a perfect annotator correcting
the regions put in front of them). Strategies:

- ``queue``: what a project's review queue shows by default (``spherelabel.selection``):
  superpixel regions of the feature cube ranked by uncertainty, diversity and class balance,
  with per-scan and per-class quotas;
- ``uncertainty``: thresholded regions (``spherelabel.review``) of the ensemble's mutual
  information, ranked across scans, best region first;
- ``entropy``: the same regions cut from the predictive (total) entropy instead;
- ``random``: square blocks at uniformly random annotatable pixels, their areas drawn from the
  sizes of the mutual-information review regions of the same predictions (so random regions are
  as large as the ones the queue would show); ``block_side`` squares when there is none.

A pixel is annotatable when it has a return (not Void), its ground truth is known (not 255) and
nobody labelled it yet. A region larger than the budget left is cut to its most uncertain pixels
(random blocks: to the pixels nearest their centre), so a round never exceeds its budget. When the
queue runs dry before the budget is spent, the candidate share (``top_fraction``) is doubled and
the regions cut again, up to ``max_widen`` times.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from .review import ReviewParams, ReviewRegion, rank_across, review_regions
from .scan import UNLABELLED
from .selection import Candidates, SelectionParams, pick_masks, scan_candidates
from .uncertainty import EnsembleStats

Strategy = Literal["queue", "uncertainty", "entropy", "random"]
STRATEGIES: tuple[str, ...] = ("queue", "uncertainty", "entropy", "random")


class OracleParams(BaseModel):
    """How strategies cut regions (saved with the benchmark's results)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    review: ReviewParams = ReviewParams(min_area=8)
    selection: SelectionParams = SelectionParams()
    max_widen: int = Field(default=3, ge=0, description="times top_fraction may double")
    block_side: int = Field(default=8, ge=1, description="random block side without region sizes")
    max_tries: int = Field(default=2000, ge=1, description="random blocks tried per round")


@dataclass
class PoolScan:
    """One scan of the annotation pool.

    truth: (H, W) uint8 ground truth (255 = unknown; Void where no return).
    void: (H, W) bool, True where the pixel has no return.
    labels: (H, W) uint8 the labels so far (255 = not labelled); the oracle writes into it.
    """

    name: str
    truth: np.ndarray
    void: np.ndarray
    labels: np.ndarray

    def annotatable(self) -> np.ndarray:
        """(H, W) bool: a return, known truth and not labelled yet."""
        return ~self.void & (self.truth != UNLABELLED) & (self.labels == UNLABELLED)

    @property
    def labelled_pixels(self) -> int:
        """Labelled pixels with a return (what annotation effort is counted in)."""
        return int(np.count_nonzero((self.labels != UNLABELLED) & ~self.void))


@dataclass(frozen=True)
class Annotation:
    """What one oracle pass did: pixels labelled, and how many of them the model had wrong."""

    annotated: int
    corrected: int


def empty_labels(void: np.ndarray, void_id: int) -> np.ndarray:
    """(H, W) uint8 label map with nothing labelled: 255 everywhere, ``void_id`` where ``void``
    (Void is known from the density map, no person paints it)."""
    labels = np.full(void.shape, UNLABELLED, dtype=np.uint8)
    labels[void] = void_id
    return labels


def annotate(
    scan: PoolScan, pick: np.ndarray, pseudo_label: np.ndarray | None = None
) -> Annotation:
    """Copy the ground truth onto the annotatable pixels of ``pick`` ((H, W) bool), in place.

    ``pseudo_label`` (H, W) uint8, if given, counts the pixels whose prediction was wrong.
    """
    todo = pick & scan.annotatable()
    scan.labels[todo] = scan.truth[todo]
    corrected = 0
    if pseudo_label is not None:
        corrected = int(np.count_nonzero(todo & (pseudo_label != scan.truth)))
    return Annotation(int(np.count_nonzero(todo)), corrected)


def select(
    strategy: str,
    pool: Sequence[PoolScan],
    stats: Sequence[EnsembleStats],
    budget: int,
    *,
    params: OracleParams | None = None,
    rng: np.random.Generator,
    cubes: Sequence[np.ndarray] | None = None,
    candidates: Sequence[Candidates] | None = None,
) -> list[np.ndarray]:
    """One (H, W) bool pick per pool scan: annotatable pixels only, ``budget`` pixels at most in
    total. ``stats`` are the ensemble's current outputs on the pool scans, in the same order;
    ``cubes`` their (C, H, W) feature channels (``queue`` cuts its superpixels from them, unless
    ``candidates`` from ``queue_candidates`` are given)."""
    params = params or OracleParams()
    if len(stats) != len(pool):
        raise ValueError(f"{len(stats)} predictions for {len(pool)} pool scans")
    if strategy == "queue":
        if candidates is None:
            if cubes is None or len(cubes) != len(pool):
                raise ValueError("strategy 'queue' needs the feature cube of every pool scan")
            candidates = queue_candidates(pool, stats, cubes, params)
        return pick_masks(candidates, budget, params=params.selection)
    if strategy == "uncertainty":
        return _region_picks([s.mutual_info for s in stats], pool, stats, budget, params)
    if strategy == "entropy":
        return _region_picks([s.entropy for s in stats], pool, stats, budget, params)
    if strategy == "random":
        sizes = [
            r.area
            for scan, st in zip(pool, stats, strict=True)
            for r in _regions(st.mutual_info, scan, st, np.zeros_like(scan.void), params.review)
        ]
        return random_blocks(
            [p.annotatable() for p in pool],
            budget,
            sizes or [params.block_side**2],
            rng=rng,
            max_tries=params.max_tries,
        )
    raise ValueError(f"unknown strategy {strategy!r}; choose from {', '.join(STRATEGIES)}")


def queue_candidates(
    pool: Sequence[PoolScan],
    stats: Sequence[EnsembleStats],
    cubes: Sequence[np.ndarray],
    params: OracleParams | None = None,
) -> list[Candidates]:
    """The review queue's candidate regions of every pool scan (its free pixels only)."""
    params = params or OracleParams()
    return [
        scan_candidates(st, cube, free=p.annotatable(), params=params.selection, scan=p.name)
        for p, st, cube in zip(pool, stats, cubes, strict=True)
    ]


def _regions(
    score: np.ndarray,
    scan: PoolScan,
    st: EnsembleStats,
    taken: np.ndarray,
    review: ReviewParams,
) -> list[ReviewRegion]:
    return review_regions(
        score,
        pseudo_label=st.pseudo_label,
        confidence=st.confidence,
        void=scan.void,
        verified=~scan.annotatable() | taken,
        params=review,
        scan=scan.name,
    )


def _region_picks(
    scores: list[np.ndarray],
    pool: Sequence[PoolScan],
    stats: Sequence[EnsembleStats],
    budget: int,
    params: OracleParams,
) -> list[np.ndarray]:
    picks = [np.zeros(p.void.shape, dtype=bool) for p in pool]
    index = {p.name: i for i, p in enumerate(pool)}
    if len(index) != len(pool):
        raise ValueError("pool scan names must be unique")
    remaining = budget
    fraction = params.review.top_fraction
    for _ in range(params.max_widen + 1):
        review = params.review.model_copy(update={"top_fraction": fraction})
        queue = rank_across(
            {p.name: _regions(scores[i], p, stats[i], picks[i], review) for i, p in enumerate(pool)}
        )
        for region in queue:
            i = index[str(region.scan)]
            free = region.full_mask(pool[i].void.shape[0]) & pool[i].annotatable() & ~picks[i]
            n = int(np.count_nonzero(free))
            if n > remaining:  # the region's most uncertain pixels fill what is left
                idx = np.flatnonzero(free)
                best = idx[np.argsort(-scores[i].ravel()[idx], kind="stable")[:remaining]]
                free = np.zeros_like(free)
                free.flat[best] = True
                n = remaining
            picks[i] |= free
            remaining -= n
            if remaining <= 0:
                return picks
        if fraction >= 1.0:
            break
        fraction = min(1.0, 2 * fraction)
    return picks


def random_blocks(
    free: Sequence[np.ndarray],
    budget: int,
    areas: Sequence[int],
    *,
    rng: np.random.Generator,
    max_tries: int = 2000,
) -> list[np.ndarray]:
    """Random square blocks over several scans, ``budget`` pixels at most in total.

    free: per scan (H, W) bool, the pixels a block may take. Each block picks a scan in
    proportion to its free pixels, a centre among them, and a side ``ceil(sqrt(area))`` with
    ``area`` drawn from ``areas``; columns wrap around the azimuth seam, rows are clipped. A block
    that would overshoot keeps the free pixels nearest its centre.
    """
    picks = [np.zeros(f.shape, dtype=bool) for f in free]
    left = [f.copy() for f in free]
    counts = np.array([np.count_nonzero(m) for m in left], dtype=np.float64)
    remaining = budget
    for _ in range(max_tries):
        if remaining <= 0 or counts.sum() == 0:
            break
        i = int(rng.choice(len(left), p=counts / counts.sum()))
        h, w = left[i].shape
        centre = int(rng.choice(np.flatnonzero(left[i])))
        r, c = divmod(centre, w)
        side = max(1, math.ceil(math.sqrt(int(rng.choice(np.asarray(areas))))))
        rows = np.arange(max(0, r - side // 2), min(h, r - side // 2 + side))
        cols = np.arange(c - side // 2, c - side // 2 + side) % w
        block = np.zeros((h, w), dtype=bool)
        block[np.ix_(rows, cols)] = True
        block &= left[i]
        n = int(np.count_nonzero(block))
        if n > remaining:
            rr, cc = np.nonzero(block)
            dc = np.abs(cc - c)
            dist = (rr - r) ** 2 + np.minimum(dc, w - dc) ** 2
            keep = np.argsort(dist, kind="stable")[:remaining]
            block[:] = False
            block[rr[keep], cc[keep]] = True
            n = remaining
        picks[i] |= block
        left[i] &= ~block
        counts[i] -= n
        remaining -= n
    return picks


def seed_labels(scan: PoolScan, pixels: int, *, side: int, rng: np.random.Generator) -> Annotation:
    """Seed a scan with ``pixels`` ground-truth pixels in random ``side``-square blocks (the
    sparse strokes a person paints to start a scan), in place."""
    (pick,) = random_blocks([scan.annotatable()], pixels, [side * side], rng=rng)
    return annotate(scan, pick)
