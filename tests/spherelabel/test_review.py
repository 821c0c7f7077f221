"""Review regions: thresholds, clean-up, components across the azimuth seam, ranking, JSON."""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pytest
from pydantic import ValidationError

from spherelabel.review import ReviewParams, ReviewRegion, rank_across, review_regions, review_stats
from spherelabel.uncertainty import ensemble_stats

H, W = 40, 120


def _run(mi: np.ndarray, params: ReviewParams | None = None, **kw: Any) -> list[ReviewRegion]:
    """review_regions with one pseudo-label class (1) and confidence 0.6 everywhere."""
    label = np.ones(mi.shape, np.uint8)
    conf = np.full(mi.shape, 0.6, np.float32)
    return review_regions(mi, pseudo_label=label, confidence=conf, params=params, **kw)


def _two_blobs() -> np.ndarray:
    mi = np.zeros((H, W), np.float32)
    mi[5:15, 10:30] = 0.5  # area 200, score 0.5 * sqrt(200) = 7.07
    mi[25:31, 60:70] = 0.9  # area 60, score 0.9 * sqrt(60) = 6.97
    return mi


def test_two_blobs_give_two_regions_ranked_by_score() -> None:
    mi = _two_blobs()
    regions = _run(mi, params=ReviewParams(threshold=0.1, min_area=10))
    assert [r.rank for r in regions] == [0, 1]
    big, small = regions
    assert (big.area, small.area) == (200, 60)
    assert (big.row_start, big.row_stop, big.col_start, big.col_stop) == (5, 15, 10, 30)
    assert (small.row_start, small.row_stop, small.col_start, small.col_stop) == (25, 31, 60, 70)
    assert big.score == pytest.approx(0.5 * np.sqrt(200), rel=1e-6)
    assert small.mean_mi == pytest.approx(0.9) and small.max_mi == pytest.approx(0.9)
    assert big.mask.shape == (10, 20) and big.mask.all()
    assert big.majority_class == 1 and big.majority_fraction == 1.0
    assert big.mean_confidence == pytest.approx(0.6)
    # the total-MI score ranks the big blob far ahead; mean MI alone puts the hot one first
    by_sum = _run(mi, params=ReviewParams(threshold=0.1, score="sum"))
    assert [r.area for r in by_sum] == [200, 60] and by_sum[0].score == pytest.approx(100.0)
    by_mean = _run(mi, params=ReviewParams(threshold=0.1, score="mean"))
    assert [r.area for r in by_mean] == [60, 200]


def test_blob_across_the_seam_is_one_region() -> None:
    mi = np.zeros((H, W), np.float32)
    mi[10:20, W - 6 :] = 0.7
    mi[12:22, :5] = 0.7
    params = ReviewParams(threshold=0.1, min_area=10)
    (region,) = _run(mi, params=params)
    assert region.area == 60 + 50
    assert region.wraps and (region.col_start, region.col_stop) == (W - 6, 5)
    assert region.width == 11 and (region.row_start, region.row_stop) == (10, 22)
    assert region.mask.shape == (12, 11)
    assert np.array_equal(region.full_mask(H), mi > 0)
    # diagonal contact only across the seam: joined by 8- but not by 4-connectivity
    diag = np.zeros((H, W), np.float32)
    diag[10:20, W - 6 :] = 0.7
    diag[20:30, :5] = 0.7
    none = ReviewParams(threshold=0.1, min_area=10, open_radius=0, close_radius=0)
    assert len(_run(diag, params=none)) == 1
    four = none.model_copy(update={"connectivity": 4})
    assert len(_run(diag, params=four)) == 2


def test_morphology_wraps_around_the_seam() -> None:
    # a 3-column-wide band split 2 + 1 across the seam survives a radius-1 opening only if the
    # opening sees both sides; closing then bridges a one-column gap that straddles column 0
    mi = np.zeros((H, W), np.float32)
    mi[5:15, W - 2 :] = 0.5
    mi[5:15, :1] = 0.5
    opened = ReviewParams(threshold=0.1, min_area=5, open_radius=1, close_radius=0)
    (region,) = _run(mi, params=opened)
    assert region.area == 30 and (region.col_start, region.col_stop) == (W - 2, 1)
    gap = np.zeros((H, W), np.float32)
    gap[5:15, W - 3 :] = 0.5
    gap[5:15, 1:4] = 0.5  # column 0 empty
    closed = ReviewParams(threshold=0.1, min_area=5, open_radius=0, close_radius=1)
    (bridged,) = _run(gap, params=closed)
    assert bridged.area == 70 and bridged.width == 7


def test_verified_and_void_pixels_are_excluded() -> None:
    mi = _two_blobs()
    verified = np.zeros((H, W), bool)
    verified[:, 50:] = True  # the hot blob is verified already
    void = np.zeros((H, W), bool)
    void[5:10, 10:30] = True  # half the big blob has no points
    params = ReviewParams(threshold=0.1, min_area=10)
    (region,) = _run(mi, void=void, verified=verified, params=params)
    assert region.area == 100 and region.row_start == 10
    assert not (region.full_mask(H) & (verified | void)).any()
    # the quantile is taken over the 40 x 60 valid, non-verified pixels only
    hot = np.zeros((H, W), np.float32)
    hot[0:20, 0:10] = np.linspace(0.01, 1.0, 200).reshape(20, 10)
    hot[:, 60:] = 5.0  # would win any quantile, but verified
    verified = np.zeros((H, W), bool)
    verified[:, 60:] = True
    q = ReviewParams(top_fraction=0.04, min_area=1, open_radius=0, close_radius=0)
    (top,) = _run(hot, verified=verified, params=q)
    assert top.area == 96 and top.row_start == 10  # 4% of 2400 = 96 hottest pixels


def test_minimum_area_and_max_regions() -> None:
    mi = _two_blobs()
    assert len(_run(mi, params=ReviewParams(threshold=0.1, min_area=61))) == 1
    assert len(_run(mi, params=ReviewParams(threshold=0.1, min_area=60))) == 2
    assert _run(mi, params=ReviewParams(threshold=0.1, min_area=201)) == []
    capped = _run(mi, params=ReviewParams(threshold=0.1, max_regions=1))
    assert len(capped) == 1 and capped[0].area == 200


def test_opening_removes_speckle_and_thin_lines() -> None:
    mi = _two_blobs()
    mi[35, :] = 0.8  # a one-pixel class-boundary line
    mi[2, 100] = 0.8  # a lone pixel
    regions = _run(mi, params=ReviewParams(threshold=0.1, min_area=1))
    assert [r.area for r in regions] == [200, 60]
    for kind in ("cross", "disk"):
        p = ReviewParams(threshold=0.1, min_area=1, structure=kind)
        assert len(_run(mi, params=p)) == 2


def test_majority_class_and_confidence() -> None:
    mi = np.zeros((H, W), np.float32)
    mi[5:15, 10:20] = 0.5
    label = np.zeros((H, W), np.uint8)
    label[5:15, 10:17] = 3  # 70 of 100 pixels
    label[5:15, 17:20] = 4
    conf = np.zeros((H, W), np.float32)
    conf[5:15, 10:20] = np.linspace(0.4, 0.6, 100).reshape(10, 10)
    (r,) = review_regions(
        mi, pseudo_label=label, confidence=conf, params=ReviewParams(threshold=0.1)
    )
    assert r.majority_class == 3 and r.majority_fraction == pytest.approx(0.7)
    assert r.mean_confidence == pytest.approx(0.5)


def test_rank_across_scans_and_json_round_trip() -> None:
    mi = _two_blobs()
    a = _run(mi, params=ReviewParams(threshold=0.1), scan="ignored")
    b = _run(mi * 2, params=ReviewParams(threshold=0.1))
    queue = rank_across({"scan_a": a, "scan_b": b})
    assert [r.scan for r in queue] == ["scan_b", "scan_b", "scan_a", "scan_a"]
    assert [r.rank for r in queue] == [0, 1, 0, 1]
    assert all(x.score >= y.score for x, y in zip(queue, queue[1:], strict=False))
    assert len(rank_across({"scan_a": a, "scan_b": b}, limit=3)) == 3
    text = json.dumps([r.to_dict() for r in queue])
    back = [ReviewRegion.from_dict(d) for d in json.loads(text)]
    for x, y in zip(back, queue, strict=True):
        assert np.array_equal(x.mask, y.mask) and x.to_dict() == y.to_dict()


def test_review_stats_from_an_ensemble() -> None:
    p = np.full((3, 4, H, W), 0.25, np.float32)
    block = (slice(10, 20), slice(30, 50))
    for m in range(3):  # members disagree inside the block only
        p[m, :, block[0], block[1]] = 0.02
        p[m, m + 1, block[0], block[1]] = 0.94
    void = np.zeros((H, W), bool)
    void[0:5] = True
    stats = ensemble_stats(p, void)
    (region,) = review_stats(stats, params=ReviewParams(threshold=0.05), scan="s1")
    assert region.scan == "s1" and region.area == 200
    assert (region.row_start, region.col_start) == (10, 30)


def test_params_are_validated_and_degenerate_maps_give_nothing() -> None:
    with pytest.raises(ValidationError):
        ReviewParams(top_fraction=0.0)
    with pytest.raises(ValidationError):
        ReviewParams(min_area=10, unknown=1)  # type: ignore[call-arg]
    zero = np.zeros((H, W), np.float32)
    assert _run(zero) == []
    assert _run(zero, void=np.ones((H, W), bool)) == []
    with pytest.raises(ValueError, match="verified"):
        _run(zero, verified=np.zeros((3, 3), bool))


def test_band_around_the_whole_sphere_has_a_plain_full_width_box() -> None:
    mi = np.zeros((H, W), np.float32)
    mi[8:14, :] = 0.4
    (band,) = _run(mi, params=ReviewParams(threshold=0.1))
    assert (band.col_start, band.col_stop) == (0, W) and not band.wraps
    assert band.area == 6 * W and np.array_equal(band.full_mask(H), mi > 0)


def test_region_touching_the_grid_top_is_kept_whole() -> None:
    mi = np.zeros((H, W), np.float32)
    mi[0:6, 20:40] = 0.4
    mi[H - 4 :, 50:60] = 0.6
    regions = _run(mi, params=ReviewParams(threshold=0.1, min_area=10))
    assert sorted(r.area for r in regions) == [40, 120]
    assert np.array_equal(regions[0].full_mask(H) | regions[1].full_mask(H), mi > 0)


def test_review_stats_can_cut_regions_from_the_predictive_entropy() -> None:
    p = np.full((3, 4, H, W), 0.25, np.float32)  # everywhere: members agree on being unsure
    p[:, :, :, 60:] = 0.02
    p[:, 1, :, 60:] = 0.94  # right half: agreed and confident
    for m in range(3):  # a block of disagreement, each member confident of another class
        p[m, :, 10:20, 70:90] = 0.02
        p[m, m + 1, 10:20, 70:90] = 0.94
    stats = ensemble_stats(p, np.zeros((H, W), bool))
    by_mi = review_stats(stats, params=ReviewParams(threshold=0.05))
    by_entropy = review_stats(stats, params=ReviewParams(map="entropy", threshold=1.0))
    assert [(r.row_start, r.col_start, r.area) for r in by_mi] == [(10, 70, 200)]
    # entropy also raises the unsure left half, where MI is zero (agreed uncertainty)
    assert {(r.row_start, r.col_start) for r in by_entropy} >= {(0, 0), (10, 70)}
    assert max(r.area for r in by_entropy) >= H * 60
    with pytest.raises(ValidationError):
        ReviewParams(map="variance")  # type: ignore[arg-type]
