"""Superpixel regions (azimuth wrap) and the review queue's ranking: diversity, class, quotas."""

from __future__ import annotations

import numpy as np
import pytest

from spherelabel.selection import (
    Candidates,
    SelectionParams,
    class_boost,
    pick_masks,
    queue_regions,
    scan_candidates,
    select,
)
from spherelabel.superpixels import SuperpixelParams, guide_image, superpixels
from spherelabel.uncertainty import ensemble_stats


def _band(h: int = 20, w: int = 100) -> np.ndarray:
    """(1, H, W) guide: 1 on a 10-column band across the seam (columns 95..99 and 0..4)."""
    g = np.zeros((1, h, w), np.float32)
    g[:, :, :5] = 1.0
    g[:, :, -5:] = 1.0
    return g


def test_segment_across_the_seam_is_one_region() -> None:
    guide = _band()
    void = np.zeros(guide.shape[1:], bool)
    params = SuperpixelParams(segments=10, compactness=0.1, min_area=1)
    seg = superpixels(guide, void, params=params)
    assert seg.min() >= 1
    assert np.mean(seg[:, 0] == seg[:, -1]) >= 0.9
    # the band's segments hold band pixels only (they follow the feature edge)
    for lab in np.unique(seg[:, 0]):
        assert guide[0][seg == lab].mean() > 0.9
    # without wrap padding the seam cuts every band segment in two
    cut = superpixels(guide, void, params=params.model_copy(update={"pad": 0}))
    assert not np.any(cut[:, 0] == cut[:, -1])


def test_void_pixels_belong_to_no_segment() -> None:
    rng = np.random.default_rng(0)
    cube = rng.normal(size=(4, 30, 90)).astype(np.float32)
    void = np.zeros((30, 90), bool)
    void[:5] = True
    guide = guide_image(cube, void)
    assert guide.shape == (3, 30, 90) and not guide[:, void].any()
    seg = superpixels(guide, void, params=SuperpixelParams(segments=40))
    assert (seg[void] == 0).all() and (seg[~void] > 0).mean() > 0.95


def _cands(
    scan: str, u: list[float], desc: list[list[float]], klass: list[int], k: int = 4
) -> Candidates:
    """Candidates of a (4, 4 * n) scan: candidate i is the 4 x 4 block i."""
    n = len(u)
    seg = np.repeat(np.arange(1, n + 1), 4)[None].repeat(4, axis=0).astype(np.int32)
    pl = np.zeros(seg.shape, np.uint8)
    for i, c in enumerate(klass):
        pl[seg == i + 1] = c
    return Candidates(
        scan=scan,
        segments=seg,
        ids=np.arange(1, n + 1),
        area=np.full(n, 16),
        uncertainty=np.array(u, float),
        majority=np.array(klass),
        descriptor=np.array(desc, np.float32),
        score_map=np.repeat(np.array(u, np.float32), 4)[None].repeat(4, axis=0),
        pseudo_label=pl,
        confidence=np.ones(seg.shape, np.float32),
        class_pixels=np.bincount(klass, minlength=k) * 16,
    )


NEUTRAL = SelectionParams(class_balance=0.0, max_scan_share=1.0, max_class_share=1.0)


def test_diversity_takes_the_distinct_region_second() -> None:
    # five near-identical, very uncertain regions and one different, less uncertain one
    c = _cands("a", [1.0] * 5 + [0.7], [[0.0, 0.0]] * 5 + [[5.0, 5.0]], [1] * 6)
    diverse = select([c], max_items=2, params=NEUTRAL.model_copy(update={"diversity": 0.6}))
    assert [ch.index for ch in diverse] == [0, 5]
    plain = select([c], max_items=2, params=NEUTRAL.model_copy(update={"diversity": 0.0}))
    assert [ch.index for ch in plain] == [0, 1]
    scores = [ch.score for ch in select([c], max_items=6, params=NEUTRAL)]
    assert scores == sorted(scores, reverse=True)


def test_rare_predicted_class_is_boosted() -> None:
    boost = class_boost(np.array([0, 900, 300, 90, 10]), SelectionParams(class_balance=0.5))
    assert boost[4] > boost[3] > 1.0 > boost[2] > boost[1]
    assert boost.max() == 4.0  # clipped at max_boost
    # class 3 is predicted on one region of ten: it goes first although a little less uncertain
    c = _cands("a", [1.0] * 9 + [0.8], [[float(i), 0.0] for i in range(10)], [1] * 9 + [3])
    first = select([c], max_items=1, params=SelectionParams(diversity=0.0))
    assert first[0].index == 9


def test_quotas_spread_the_queue_over_scans_and_classes() -> None:
    hot = _cands("hot", [1.0] * 6, [[float(i), 0.0] for i in range(6)], [1] * 6)
    cold = _cands("cold", [0.1] * 6, [[float(i), 1.0] for i in range(6)], [2] * 6)
    params = SelectionParams(
        diversity=0.0, class_balance=0.0, max_scan_share=0.5, max_class_share=1.0
    )
    picked = select([hot, cold], max_items=4, params=params)
    assert [ch.scan for ch in picked].count(0) == 2
    # classes: 40 % of the items at most while other classes have candidates
    one_scan = _cands(
        "s", [1.0] * 6 + [0.1] * 4, [[float(i), 0.0] for i in range(10)], [1] * 6 + [2] * 4
    )
    params = SelectionParams(diversity=0.0, class_balance=0.0, max_class_share=0.4)
    picked = select([one_scan], max_items=5, params=params)
    classes = [int(one_scan.majority[ch.index]) for ch in picked]
    assert classes[:4].count(1) == 2 and classes[:4].count(2) == 2
    assert len(picked) == 5  # the second pass, without quotas, fills the budget
    # quotas never leave the budget unspent when candidates remain
    assert len(select([hot], max_items=6, params=params)) == 6


def test_the_head_of_the_queue_spans_the_classes() -> None:
    # class 5's regions are all far more uncertain: the total quota alone would still put eight
    # of them first (40 % of 20); along the way no class holds more than 40 % of what is chosen
    u = [3.0] * 12 + [0.3] * 6 + [0.25] * 6 + [0.2] * 6
    klass = [5] * 12 + [2] * 6 + [4] * 6 + [1] * 6
    c = _cands("s", u, [[float(i), 0.0] for i in range(len(u))], klass, k=6)
    params = SelectionParams(diversity=0.0, class_balance=0.0, max_class_share=0.4)
    picked = [int(c.majority[ch.index]) for ch in select([c], max_items=20, params=params)]
    assert len(set(picked[:5])) >= 3 and picked[0] == 5
    for n in range(2, 21):
        held = max(picked[:n].count(k) for k in set(picked[:n]))
        assert held <= max(1, 0.4 * n + 1e-9) or held == 1
    assert picked.count(5) == 8  # the total quota is unchanged
    # pixel budgets (simulate): the same along the way, in pixels
    pix = select([c], budget=16 * 10, params=params)
    assert len({int(c.majority[ch.index]) for ch in pix[:5]}) >= 3


def test_queue_and_picks_from_real_stats() -> None:
    rng = np.random.default_rng(3)
    h, w, k, m = 30, 120, 4, 3
    truth = np.ones((h, w), np.uint8)
    truth[:, 40:60] = 2
    truth[10:20, 100:] = 3
    z = rng.normal(0, 1.0, (m, k, h, w))
    z[:, 0] = -9
    for c in (1, 2, 3):
        z[:, c] += 3.0 * (truth == c)
    z[:, :, :, 50:70] = rng.normal(0, 1.0, (m, k, h, 20))  # members disagree here
    probs = np.exp(z - z.max(axis=1, keepdims=True))
    probs /= probs.sum(axis=1, keepdims=True)
    void = np.zeros((h, w), bool)
    void[:3] = True
    stats = ensemble_stats(probs.astype(np.float32), void)
    cube = np.stack([truth.astype(np.float32), rng.normal(size=(h, w)).astype(np.float32)])
    free = np.ones((h, w), bool)
    free[:, :10] = False  # labelled already
    params = SelectionParams(superpixels=SuperpixelParams(segments=60), items_per_scan=8)
    cands = [scan_candidates(stats, cube, free=free, params=params, scan=s) for s in "ab"]
    queue = queue_regions(cands, params=params)
    assert set(queue) == {"a", "b"} and all(len(v) == 8 for v in queue.values())
    for regions in queue.values():
        assert [r.rank for r in regions] == list(range(8))
        for r in regions:
            full = r.full_mask(h)
            assert full.sum() == r.area and not (full & (void | ~free)).any()
    picks = pick_masks(cands, 500, params=params)
    assert sum(int(p.sum()) for p in picks) == 500
    assert not any((p & (void | ~free)).any() for p in picks)
    # the disagreement band is where the picks go
    band = np.zeros((h, w), bool)
    band[:, 50:70] = True
    assert sum(int((p & band).sum()) for p in picks) > 0.5 * 500


def test_select_needs_one_limit() -> None:
    c = _cands("a", [1.0], [[0.0]], [1])
    with pytest.raises(ValueError, match="exactly one"):
        select([c], params=NEUTRAL)
