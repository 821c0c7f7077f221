"""Semantic3D hybrid subsampling: rare classes enriched, then one point per (class, voxel)."""

from __future__ import annotations

import numpy as np
import pytest

from spherelabel.errors import ConfigError
from spherelabel.scan import UNLABELLED, Scan
from spherelabel.subsample import (
    SubsampleParams,
    hybrid_subsample,
    hybrid_subsample_indices,
    stratified_indices,
    voxel_indices,
)


def _cloud(n: int = 100_000, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Points in a 10 m cube; classes 1–3 common, 7 (0.5 %) and 8 (0.3 %) rare, 255 (2 %)."""
    rng = np.random.default_rng(seed)
    xyz = rng.uniform(0, 10, (n, 3))
    labels = rng.choice([1, 2, 3], n).astype(np.uint8)
    pick = rng.permutation(n)
    labels[pick[:500]] = 7
    labels[pick[500:800]] = 8
    labels[pick[800:2800]] = UNLABELLED
    return xyz, labels


def test_rare_classes_are_kept_whole_within_their_budget() -> None:
    xyz, labels = _cloud()
    params = SubsampleParams(target_points=20_000, voxel_m=None)
    result = hybrid_subsample_indices(xyz, labels, params, seed=1)
    assert result.rare == [7, 8]  # 255 is never rare
    assert len(result.index) == 20_000 == result.stratified
    kept = labels[result.index]
    assert (kept == 7).sum() == 500 and (kept == 8).sum() == 300
    # the common classes keep their mix
    share = np.bincount(kept[kept < 4], minlength=4)[1:] / (kept < 4).sum()
    np.testing.assert_allclose(share, 1 / 3, atol=0.02)


def test_rare_budget_is_shared_evenly_with_top_up() -> None:
    labels = np.ones(100_000, dtype=np.uint8)
    labels[:900] = 5
    labels[900:1800] = 6
    labels[1800:1900] = 7
    params = SubsampleParams(target_points=10_000, rare_budget=0.1, voxel_m=None)
    index, rare = stratified_indices(labels, params, np.random.default_rng(0))
    counts = np.bincount(labels[index], minlength=8)
    assert rare == [5, 6, 7]
    assert counts[7] == 100  # smaller than its share: all of it, the rest goes to 5 and 6
    assert counts[5] == counts[6] == 450
    assert len(index) == 10_000 and len(np.unique(index)) == 10_000


def test_small_clouds_skip_stage_one() -> None:
    xyz, labels = _cloud(5_000)
    result = hybrid_subsample_indices(xyz, labels, SubsampleParams(voxel_m=None))
    np.testing.assert_array_equal(result.index, np.arange(5_000))


def test_voxel_grid_keeps_one_point_per_class_and_voxel() -> None:
    g = (np.arange(10) * 0.002 + 0.0005)[:, None]  # 10 points 2 mm apart in one 2 cm voxel
    xyz = np.hstack([g, np.zeros((10, 2))])
    xyz = np.vstack([xyz, xyz + [0.04, 0, 0]])  # and a second voxel
    labels = np.array([1] * 5 + [2] * 5 + [1] * 10, dtype=np.uint8)
    rng = np.random.default_rng(0)
    per_class = voxel_indices(xyz, 0.02, rng, labels)
    assert len(per_class) == 3  # voxel 1: one of class 1 and one of class 2; voxel 2: one
    assert sorted(labels[per_class].tolist()) == [1, 1, 2]
    assert len(voxel_indices(xyz, 0.02, rng)) == 2


def test_both_stages_are_deterministic_per_seed() -> None:
    xyz, labels = _cloud()
    params = SubsampleParams(target_points=30_000, voxel_m=0.3)
    a = hybrid_subsample_indices(xyz, labels, params, seed=4)
    b = hybrid_subsample_indices(xyz, labels, params, seed=4)
    c = hybrid_subsample_indices(xyz, labels, params, seed=5)
    np.testing.assert_array_equal(a.index, b.index)
    assert not np.array_equal(a.index, c.index)
    assert a.stratified == 30_000 and len(a.index) < 30_000
    assert np.all(np.diff(a.index) > 0)
    # enrichment survives the voxel grid: rare share after both stages above the raw 0.8 %
    assert np.isin(labels[a.index], [7, 8]).mean() > 0.02


def test_scan_version_keeps_attributes_aligned_and_notes_it() -> None:
    xyz, labels = _cloud(50_000)
    scan = Scan(
        xyz=xyz,
        offset=np.array([500_000.0, 4_000_000.0, 0.0]),
        labels=labels,
        intensity=np.arange(50_000, dtype=np.float32),
        fields={"row_index": np.arange(50_000, dtype=np.int32)},
    )
    out = hybrid_subsample(scan, SubsampleParams(target_points=10_000, voxel_m=0.2), seed=2)
    assert len(out) < 10_000
    index = out.fields["row_index"]
    np.testing.assert_array_equal(out.labels, labels[index])
    np.testing.assert_array_equal(out.intensity, index.astype(np.float32))
    np.testing.assert_allclose(out.world_xyz(), scan.world_xyz()[index])
    assert "hybrid subsample: 50000 -> 10000" in out.report.notes[-1]


def test_unlabelled_clouds_are_sampled_and_voxelised() -> None:
    xyz, _ = _cloud(20_000)
    result = hybrid_subsample_indices(xyz, None, SubsampleParams(target_points=5_000))
    assert result.stratified == 5_000 and len(result.index) == 5_000  # 1 cm voxels: no merges


def test_bad_input_is_a_config_error() -> None:
    xyz, labels = _cloud(1_000)
    with pytest.raises(ConfigError, match="labels for"):
        hybrid_subsample_indices(xyz, labels[:10])
    huge = np.array([[0.0, 0.0, 0.0], [1e6, 1e6, 1e6]])
    with pytest.raises(ConfigError, match="too fine"):
        voxel_indices(huge, 1e-4, np.random.default_rng(0), np.zeros(2, dtype=np.uint8))
