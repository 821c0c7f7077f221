"""Occlusion-aware back-projection against the paper's every-point-gets-the-pixel-label rule."""

from __future__ import annotations

import numpy as np
import pytest

from spherelabel.backproject import (
    HOW_NONE,
    HOW_OCCLUDED_FILLED,
    HOW_OUTSIDE_FILLED,
    HOW_PIXEL_FALLBACK,
    HOW_SAME_SURFACE,
    HOW_WINNER,
    BackprojectParams,
    back_project,
    back_project_naive,
    neighbour_vote,
    spatial_order,
)
from spherelabel.errors import LabelError
from spherelabel.maps import label_mask
from spherelabel.projection import GridParams, project
from spherelabel.synthetic import SynthParams, generate_scan

GRID = GridParams(step_v_deg=1.0, step_h_deg=1.0, zenith_min_deg=60.0, zenith_max_deg=120.0)
WALL, OBJECT = 2, 3


def pixel_centre() -> np.ndarray:
    """(3,) unit direction of the centre of pixel (30, 0) of GRID (zenith 90.5°, azimuth 0.5°)."""
    t, p = np.radians(90.5), np.radians(0.5)
    return np.array([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)])


def wall_and_object() -> tuple[np.ndarray, np.ndarray, int]:
    """A wall at x = 9 m (class 2) seen around a small object at 5 m (class 3) in one pixel.

    Returns points, true labels and the index of the wall point hidden behind the object.
    """
    rng = np.random.default_rng(0)
    yz = rng.uniform(-1.5, 1.5, (20_000, 2))
    wall = np.c_[np.full(len(yz), 9.0), yz]
    obj = np.array([[5.0, 0.01, 0.01]])
    hidden = np.array([[9.0, 0.018, 0.018]])  # same pixel as the object, 4 m behind it
    xyz = np.concatenate([wall, obj, hidden]).astype(np.float32)
    labels = np.r_[np.full(len(wall), WALL), [OBJECT, WALL]].astype(np.uint8)
    return xyz, labels, len(xyz) - 1


def test_occluded_point_is_not_given_the_front_label() -> None:
    xyz, truth, hidden = wall_and_object()
    proj = project(xyz, GRID)
    assert tuple(proj.pixel[hidden]) == tuple(proj.pixel[hidden - 1])  # one pixel, two ranges
    mask = label_mask(proj, truth)
    assert mask[tuple(proj.pixel[hidden])] == OBJECT  # the annotator saw the object
    naive = back_project_naive(mask, proj)
    assert naive[hidden] == OBJECT  # the paper's rule: wrong
    bp = back_project(mask, proj, xyz)
    assert bp.labels[hidden] == WALL
    assert bp.how[hidden] == HOW_OCCLUDED_FILLED
    assert bp.labels[hidden - 1] == OBJECT and bp.how[hidden - 1] == HOW_WINNER
    assert np.array_equal(bp.labels, truth)


def test_range_tolerance_is_absolute_plus_relative() -> None:
    # three points in one pixel at 10.00, 10.15, 10.5 m: winner, then 0.15 and 0.5 m behind
    xyz = (np.array([[10.0], [10.15], [10.5]]) * pixel_centre()).astype(np.float32)
    proj = project(xyz, GRID)
    assert len({tuple(p) for p in proj.pixel}) == 1
    mask = np.zeros(GRID.shape, np.uint8)
    mask[tuple(proj.pixel[0])] = 4
    strict = back_project(
        mask, proj, xyz, BackprojectParams(range_tol_abs_m=0.1, range_tol_rel=0.0)
    )
    assert strict.how[:2].tolist() == [HOW_WINNER, HOW_OCCLUDED_FILLED]
    loose = back_project(
        mask, proj, xyz, BackprojectParams(range_tol_abs_m=0.1, range_tol_rel=0.01)
    )
    assert loose.how.tolist() == [HOW_WINNER, HOW_SAME_SURFACE, HOW_OCCLUDED_FILLED]
    # 0.5 m behind with only the other two labelled and 0.35 m away: their vote fills it
    assert loose.labels.tolist() == [4, 4, 4]


def test_outside_points_are_counted_and_filled_or_left_unlabelled() -> None:
    xyz, truth, _ = wall_and_object()
    above = np.array([[0.5, 0.0, 9.0], [9.0, 0.0, 40.0]], dtype=np.float32)  # zenith < 60°
    xyz = np.concatenate([xyz, above])
    proj = project(xyz, GRID)
    assert proj.outside_count == 2
    mask = label_mask(proj, np.r_[truth, [0, 0]].astype(np.uint8))
    filled = back_project(mask, proj, xyz, BackprojectParams(fill_max_dist_m=100.0))
    assert filled.how[-2:].tolist() == [HOW_OUTSIDE_FILLED] * 2
    assert filled.labels[-2:].tolist() == [WALL, WALL]
    assert filled.counts()["outside_filled"] == 2
    near_only = back_project(mask, proj, xyz)  # default 1 m: nothing labelled near those two
    assert near_only.labels[-2:].tolist() == [255, 255]
    kept = back_project(mask, proj, xyz, BackprojectParams(outside="unlabelled"))
    assert kept.how[-2:].tolist() == [HOW_NONE] * 2


def test_unlabelled_pixels_and_far_occluded_points() -> None:
    xyz = (np.array([[5.0], [30.0]]) * pixel_centre()).astype(np.float32)  # one pixel, 25 m apart
    proj = project(xyz, GRID)
    mask = np.full(GRID.shape, 255, np.uint8)
    assert back_project(mask, proj, xyz).labels.tolist() == [255, 255]
    mask[tuple(proj.pixel[0])] = 1
    fallback = back_project(mask, proj, xyz)
    assert fallback.how.tolist() == [HOW_WINNER, HOW_PIXEL_FALLBACK]
    assert fallback.labels.tolist() == [1, 1]
    strict = back_project(mask, proj, xyz, BackprojectParams(unresolved="unlabelled"))
    assert strict.labels.tolist() == [1, 255]


def test_mask_must_match_the_grid() -> None:
    xyz, _, _ = wall_and_object()
    proj = project(xyz, GRID)
    with pytest.raises(LabelError, match="grid"):
        back_project(np.zeros((3, 4), np.uint8), proj, xyz)
    with pytest.raises(LabelError, match="points"):
        back_project(np.zeros(GRID.shape, np.uint8), proj, xyz[:10])


def test_neighbour_vote_majority_self_exclusion_and_distance() -> None:
    donors = np.array([[0, 0, 0], [0.1, 0, 0], [0.2, 0, 0], [5, 0, 0]], dtype=np.float32)
    labels = np.array([1, 2, 2, 3], dtype=np.uint8)
    label, share, votes = neighbour_vote(donors, labels, donors[:1], k=3)
    assert (label[0], votes[0]) == (2, 3) and share[0] == pytest.approx(2 / 3)
    # as a donor itself, point 0 does not vote for itself: neighbours 1, 2, 3
    label, share, votes = neighbour_vote(donors, labels, donors[:1], k=3, query_donor=np.array([0]))
    assert (label[0], votes[0]) == (2, 3)
    label, share, votes = neighbour_vote(donors, labels, donors[:1], k=3, max_dist=0.15)
    assert votes[0] == 2 and share[0] == 0.5 and label[0] == 1  # tie -> lower class id
    label, _, votes = neighbour_vote(
        donors, labels, np.array([[50, 0, 0]], np.float32), k=2, max_dist=1
    )
    assert (label[0], votes[0]) == (255, 0)


def test_spatial_order_is_a_permutation() -> None:
    pts = np.random.default_rng(1).random((1000, 3)).astype(np.float32)
    order = spatial_order(pts)
    assert np.array_equal(np.sort(order), np.arange(1000))


def test_synthetic_scan_occlusion_aware_beats_the_papers_rule() -> None:
    scan = generate_scan("mangrove", 0, SynthParams(step_v_deg=0.75, step_h_deg=0.75))
    xyz, truth = scan.scanner_xyz(), scan.labels
    assert truth is not None
    proj = project(xyz, GridParams(step_v_deg=1.5, step_h_deg=1.5))
    mask = label_mask(proj, truth)
    naive = np.mean(back_project_naive(mask, proj) == truth)
    bp = back_project(mask, proj, xyz)
    aware = np.mean(bp.labels == truth)
    assert aware > naive + 0.02, (aware, naive)
    assert aware > 0.95
    counts = bp.counts()
    assert counts["occluded_filled"] > 0 and sum(counts.values()) == len(xyz)
