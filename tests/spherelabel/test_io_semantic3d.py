"""Semantic3D .txt + .labels: columns, label mapping through the schema's source_map."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from spherelabel.errors import LabelError
from spherelabel.io import detect_format, read_scan
from spherelabel.scan import UNLABELLED


def write_semantic3d(folder: Path, n: int, labels: np.ndarray | None) -> tuple[Path, np.ndarray]:
    rng = np.random.default_rng(4)
    table = np.column_stack(
        [
            rng.uniform(-40, 40, (n, 3)).round(3),
            rng.integers(-2048, 2047, n),
            rng.integers(0, 256, (n, 3)),
        ]
    )
    path = folder / "bildstein.txt"
    np.savetxt(path, table, fmt=["%.3f"] * 3 + ["%d"] * 4)
    if labels is not None:
        np.savetxt(path.with_suffix(".labels"), labels, fmt="%d")
    return path, table


def test_points_and_mapped_labels(tmp_path: Path) -> None:
    raw = np.array([0, 1, 2, 3, 4, 5, 6, 7, 8, 3] * 10)
    path, table = write_semantic3d(tmp_path, 100, raw)
    assert detect_format(path) == "semantic3d"
    scan = read_scan(path)
    np.testing.assert_allclose(scan.world_xyz(), table[:, :3], atol=1e-5)
    np.testing.assert_array_equal(scan.intensity, table[:, 3])
    np.testing.assert_array_equal(scan.rgb, table[:, 4:])
    assert scan.schema == "semantic3d"
    expected = np.where(raw == 0, UNLABELLED, raw)  # 0 = unlabelled in Semantic3D files
    np.testing.assert_array_equal(scan.labels, expected)


def test_without_labels_file(tmp_path: Path) -> None:
    path, _ = write_semantic3d(tmp_path, 20, None)
    assert detect_format(path) == "semantic3d"  # 7 columns
    scan = read_scan(path)
    assert scan.labels is None and scan.rgb is not None


def test_label_count_mismatch(tmp_path: Path) -> None:
    path, _ = write_semantic3d(tmp_path, 50, np.ones(49, int))
    with pytest.raises(LabelError, match="49 labels for 50 points"):
        read_scan(path)


def test_unknown_source_ids_are_noted(tmp_path: Path) -> None:
    path, _ = write_semantic3d(tmp_path, 10, np.array([1] * 9 + [42]))
    labels = read_scan(path).labels
    assert labels is not None and labels[-1] == UNLABELLED
    assert any("42" in note for note in read_scan(path).report.notes)
