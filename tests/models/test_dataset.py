"""Samples from projected folders: labels, masks folders, pseudo-labels, splits."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from models.dataset import load_sample, load_samples, split_samples
from spherelabel.errors import ConfigError, LabelError
from spherelabel.maps import CUBE_FORMAT, FeatureCube
from spherelabel.projected import save_projected
from spherelabel.projection import GridParams, project
from spherelabel.render import write_png

from .conftest import IRZ, N3


def _folder(root: Path, name: str, seed: int) -> Path:
    """A projected folder of points at pixel centres (rows 0-1 without return), 30 × 80 grid."""
    grid = GridParams.model_validate({"step_v_deg": 4.5, "step_h_deg": 4.5})
    h, w = grid.shape
    rows, cols = np.mgrid[2:h, 0:w]
    zen = np.radians(grid.zenith_min_deg + (rows + 0.5) * 4.5).ravel()
    azi = np.radians((cols + 0.5) * 4.5).ravel()
    xyz = 5.0 * np.stack([np.sin(zen) * np.cos(azi), np.sin(zen) * np.sin(azi), np.cos(zen)], 1)
    projection = project(xyz.astype(np.float32), grid)
    valid = projection.winner >= 0
    rng = np.random.default_rng(seed)
    data = np.where(valid, rng.random((6, h, w)), 0.0).astype(np.float32)
    manifest = {"format": CUBE_FORMAT, "channels": IRZ + N3, "grid": grid.model_dump(),
                "groups": {"IRZ": IRZ, "N3": N3}, "stacks": {"IRZ_N3": ["IRZ", "N3"]},
                "source": {"schema": "mangrove3d"}}  # fmt: skip
    cube = FeatureCube(data, IRZ + N3, valid, manifest)
    labels = np.where(valid, 1 + (np.arange(w) // 20)[None] % 4, 0).astype(np.uint8)
    labels[5, :10] = 255
    return save_projected(root / name, cube, projection, labels=labels, previews=False)


def test_sample_reads_cube_labels_and_void(tmp_path: Path) -> None:
    folder = _folder(tmp_path, "s0", 0)
    sample = load_sample(folder)
    assert sample.name == "s0" and sample.shape == (30, 80) and sample.channels == IRZ + N3
    assert sample.void[:2].all() and not sample.void[2:].any()
    assert sample.labels is not None and sample.labels[5, 0] == 255 and sample.labels[0, 0] == 0
    assert sample.select(N3).shape == (3, 30, 80) and len(sample.label_version) == 16
    with pytest.raises(ConfigError, match="lacks channel"):
        sample.select(["curvature"])


def test_masks_folder_replaces_the_projected_labels(tmp_path: Path) -> None:
    _folder(tmp_path / "data", "s0", 0)
    _folder(tmp_path / "data", "s1", 1)
    masks = tmp_path / "masks"
    write_png(masks / "s0.png", np.full((30, 80), 3, np.uint8))
    samples = load_samples(tmp_path / "data", masks_dir=masks)
    assert samples[0].labels is not None and np.all(samples[0].labels == 3)
    assert samples[1].labels is None  # no mask for s1 in the masks folder
    assert [s.name for s in load_samples(tmp_path / "data", masks_dir=masks,
                                         require_labels=True)] == ["s0"]  # fmt: skip
    write_png(masks / "s1.png", np.zeros((10, 10), np.uint8))
    with pytest.raises(LabelError, match="grid is"):
        load_samples(tmp_path / "data", masks_dir=masks)


def test_pseudo_labels_fill_unlabelled_pixels(tmp_path: Path) -> None:
    folder = _folder(tmp_path, "s0", 0)
    pred = tmp_path / "pred" / "s0"
    write_png(pred / "pseudo_label.png", np.full((30, 80), 2, np.uint8))
    np.save(pred / "confidence.npy", np.full((30, 80), 0.95, np.float32))
    sample = load_sample(folder, pseudo_dir=tmp_path / "pred")
    assert sample.labels is not None and sample.verified is not None
    assert sample.confidence is not None
    assert sample.labels[5, 0] == 2 and not sample.verified[5, 0]  # was 255: pseudo-label
    assert sample.verified[6, 0] and sample.confidence[6, 0] == 1.0


def test_split_by_whole_scans() -> None:
    from .conftest import toy_scan

    samples = [toy_scan(f"s{i}", i, h=8, w=16) for i in range(10)]
    train, val = split_samples(samples, 0.2, seed=1)
    assert len(train) == 8 and len(val) == 2
    assert {s.name for s in train} | {s.name for s in val} == {f"s{i}" for i in range(10)}
    assert split_samples(samples[:1], 0.5)[1] == []  # one scan: nothing to validate on
    with pytest.raises(ConfigError):
        split_samples(samples, 1.0)
