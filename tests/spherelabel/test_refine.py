"""kNN vote, Random-Forest relabelling, reprojection: measured against synthetic ground truth."""

from __future__ import annotations

import json
from functools import lru_cache

import numpy as np
import pytest
from pydantic import ValidationError

from experiments.bench.refine_bench import noisy_mask
from spherelabel.backproject import back_project, back_project_naive
from spherelabel.maps import label_mask
from spherelabel.projection import GridParams, Projection, project
from spherelabel.refine import (
    RefineParams,
    balanced_sample,
    class_histogram,
    coarse_descriptors,
    diff_mask,
    knn_vote,
    point_features,
    refine,
    reproject,
    stage3,
    voxel_centroids,
)
from spherelabel.scan import Scan
from spherelabel.schemas import load_schema
from spherelabel.synthetic import SynthParams, generate_scan

FAST = RefineParams(rf_trees=16, rf_n_jobs=1)


@lru_cache(maxsize=1)
def synthetic() -> tuple[Scan, Projection, np.ndarray]:
    """A coarse synthetic mangrove scan (beams 0.75°, ~80 k points) on a 1.5° grid + GT mask."""
    scan = generate_scan("mangrove", 0, SynthParams(step_v_deg=0.75, step_h_deg=0.75))
    assert scan.labels is not None
    proj = project(scan.scanner_xyz(), GridParams(step_v_deg=1.5, step_h_deg=1.5))
    return scan, proj, label_mask(proj, scan.labels)


def cheap_features(scan: Scan) -> tuple[np.ndarray, list[str]]:
    """xyz, range, intensity: enough for the forest's mechanics without the feature kernels."""
    xyz = scan.scanner_xyz()
    assert scan.intensity is not None
    table = np.c_[xyz, np.linalg.norm(xyz, axis=1), scan.intensity].astype(np.float32)
    return table, ["x", "y", "z", "range", "intensity"]


def test_knn_vote_fixes_an_isolated_error_and_respects_the_threshold() -> None:
    rng = np.random.default_rng(0)
    xyz = rng.normal(size=(300, 3)).astype(np.float32) * 0.1
    labels = np.full(300, 1, np.uint8)
    centre = int(np.argmin(np.linalg.norm(xyz, axis=1)))
    labels[centre] = 2
    labels[:5] = np.where(np.arange(5) == centre, 2, 255)  # a few unlabelled points
    voted, majority, share = knn_vote(xyz, labels, RefineParams(knn_k=20))
    assert voted[centre] == 1 and majority[centre] == 1 and share[centre] == 1.0
    assert np.all(voted[labels == 255] == 255)  # unlabelled points are not relabelled
    # a 50/50 neighbourhood never reaches a 0.8 majority: nothing changes
    half = np.where(np.arange(300) % 2 == 0, 3, 4).astype(np.uint8)
    voted, _, share = knn_vote(xyz, half, RefineParams(knn_k=20, vote_threshold=0.8))
    assert np.array_equal(voted[share < 0.8], half[share < 0.8])


def _neighbour_labels(xyz: np.ndarray, labels: np.ndarray, i: int, k: int) -> np.ndarray:
    """Labels of the k nearest other labelled points of point i (brute force, float64)."""
    others = np.flatnonzero((labels != 255) & (np.arange(len(labels)) != i))
    dist = np.linalg.norm(xyz[others].astype(np.float64) - xyz[i], axis=1)
    return labels[others[np.argsort(dist, kind="stable")[:k]]]


def _reference_vote(
    xyz: np.ndarray, labels: np.ndarray, k: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """knn_vote written out point by point: voted, majority, share, and how many rows tied."""
    majority = np.full(len(labels), 255, np.uint8)
    share = np.zeros(len(labels), np.float32)
    tied = 0
    for i in np.flatnonzero(labels != 255):
        counts = np.bincount(_neighbour_labels(xyz, labels, i, k), minlength=256)
        majority[i] = np.argmax(counts)  # the first of equal counts: the lower class id
        share[i] = counts.max() / k
        tied += int(np.sort(counts)[-2] == counts.max())
    voted = labels.copy()
    flip = (majority != 255) & (share >= 0.8)
    voted[flip] = majority[flip]
    return voted, majority, share, tied


@pytest.mark.parametrize("k", [1, 6, 25])
def test_knn_vote_equals_a_brute_force_reference(k: int) -> None:
    rng = np.random.default_rng(k)
    xyz = rng.random((600, 3)).astype(np.float32)
    labels = rng.choice(np.array([1, 2, 4, 255], np.uint8), size=600, p=[0.35, 0.3, 0.2, 0.15])
    region = (xyz[:, 0] < 0.4) & (labels != 255)
    labels[region] = 2  # a one-class region where votes reach 0.8 ...
    labels[np.flatnonzero(region & (xyz[:, 0] < 0.2))[::10]] = 4  # ... with errors to fix
    voted, majority, share = knn_vote(xyz, labels, RefineParams(knn_k=k))
    ref_voted, ref_majority, ref_share, tied = _reference_vote(xyz, labels, k)
    assert np.array_equal(majority, ref_majority)  # ties included: the lower class id
    assert np.array_equal(voted, ref_voted)
    np.testing.assert_allclose(share, ref_share, rtol=1e-6)
    unlabelled = labels == 255  # neither vote (the reference skips them) nor change
    assert np.all(voted[unlabelled] == 255) and np.all(majority[unlabelled] == 255)
    assert np.all(share[unlabelled] == 0)
    assert np.any(voted != labels)
    assert tied > 0 or k == 1


def test_balanced_sample_caps_each_class() -> None:
    labels = np.r_[np.full(1000, 1), np.full(30, 2), np.full(200, 4)].astype(np.uint8)
    idx = balanced_sample(labels, 100, seed=0)
    assert np.all(np.diff(idx) > 0)
    assert np.bincount(labels[idx], minlength=5).tolist() == [0, 100, 30, 0, 100]
    assert np.array_equal(idx, balanced_sample(labels, 100, seed=0))  # seeded


def test_refine_from_a_noisy_mask_beats_both_back_projections() -> None:
    scan, proj, gt = synthetic()
    xyz, truth = scan.scanner_xyz(), scan.labels
    assert truth is not None
    noisy = noisy_mask(gt, 0.05, seed=0)
    flipped = np.count_nonzero(noisy != gt)
    assert flipped == round(0.05 * np.count_nonzero(gt != 0))
    naive = np.mean(back_project_naive(noisy, proj) == truth)
    bp = back_project(noisy, proj, xyz)
    aware = np.mean(bp.labels == truth)
    ref = refine(xyz, bp.labels, FAST, features=cheap_features(scan))
    knn, final = np.mean(ref.knn == truth), np.mean(ref.labels == truth)
    assert naive < aware < knn <= final, (naive, aware, knn, final)
    assert not np.any(ref.rf_override & ~ref.suspect)  # the forest only touches suspects
    assert not np.any(ref.core & (bp.labels == 0))  # Void is never core
    assert ref.changed()["total_changed"] == np.count_nonzero(ref.labels != bp.labels)


def test_forest_skipped_with_a_single_class() -> None:
    xyz = np.random.default_rng(0).random((500, 3)).astype(np.float32)
    ref = refine(xyz, np.full(500, 3, np.uint8), FAST, features=(xyz, ["x", "y", "z"]))
    assert np.all(ref.labels == 3) and "forest skipped" in ref.notes[0]


def test_reprojection_diff_and_histograms() -> None:
    scan, proj, gt = synthetic()
    assert scan.labels is not None
    assert np.array_equal(reproject(scan.labels, proj), gt)  # the winner's label, 0 where empty
    changed = scan.labels.copy()
    winner = int(proj.winner[proj.winner >= 0][0])
    changed[winner] = 5 if changed[winner] != 5 else 4
    diff = diff_mask(gt, reproject(changed, proj))
    assert np.count_nonzero(diff) == 1 and diff[tuple(proj.pixel[winner])]
    names = load_schema("mangrove3d").names
    hist = class_histogram(np.r_[scan.labels, [255]].astype(np.uint8), names)
    assert sum(hist.values()) == len(scan.labels) + 1 and hist["unlabelled"] == 1
    assert hist["Canopy"] == np.count_nonzero(scan.labels == 3)


def test_params_validate_and_round_trip() -> None:
    params = RefineParams(knn_k=30, rf_confidence=0.8)
    assert RefineParams.model_validate(json.loads(params.model_dump_json())) == params
    with pytest.raises(ValidationError):
        RefineParams(knn_k=0)
    with pytest.raises(ValidationError):
        RefineParams(extra_field=1)  # type: ignore[call-arg]


@pytest.mark.slow
def test_stage3_with_multiscale_features_recovers_the_ground_truth() -> None:
    """The whole Stage 3 (Stage 1's features + a voxel-subsampled coarse scale) from the GT and
    from a noisy mask."""
    from spherelabel.features import FeatureParams, compute_features

    scan, proj, gt = synthetic()
    xyz, truth = scan.scanner_xyz(), scan.labels
    assert truth is not None
    stage1 = compute_features(xyz, FeatureParams(radius=0.1))
    feats = point_features(xyz, scan.intensity, stage1, coarse_radius_m=0.3)
    assert feats[0].shape == (len(xyz), len(feats[1])) and np.isfinite(feats[0]).all()
    assert {"nx", "linearity", "verticality@0.3", "intensity"} <= set(feats[1])
    for mask in (gt, noisy_mask(gt, 0.05, seed=1)):
        naive = np.mean(back_project_naive(mask, proj) == truth)
        result = stage3(
            mask, proj, xyz, intensity=scan.intensity, stage1=stage1, refine_params=FAST
        )
        assert "features" in result.refinement.timings and not result.refinement.notes
        final = np.mean(result.labels == truth)
        assert final > naive + 0.02, (final, naive)
        before = reproject(result.backprojection.labels, proj)
        assert np.array_equal(result.diff, before != result.refined_mask)
        assert result.refined_mask.shape == proj.shape


def test_coarse_scale_is_computed_on_voxel_centroids() -> None:
    rng = np.random.default_rng(0)
    xyz = rng.random((5000, 3)).astype(np.float32)
    xyz[0] = np.nan
    centroids, voxel = voxel_centroids(xyz, 0.25)
    assert voxel[0] == -1 and voxel[1:].min() == 0 and len(centroids) == voxel.max() + 1 <= 64
    for v in (0, 7):
        assert np.allclose(centroids[v], xyz[voxel == v].mean(axis=0), atol=1e-5)
    coarse = coarse_descriptors(xyz, 0.6, 0.25)
    assert np.isnan(coarse["planarity"][0]) and np.isfinite(coarse["planarity"][1:]).all()
    same = voxel == voxel[1]
    assert np.all(coarse["linearity"][same] == coarse["linearity"][1])  # one value per voxel
