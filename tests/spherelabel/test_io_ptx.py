"""Leica PTX: multi-scan files, per-scan pose, missing returns, truncation."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from spherelabel.errors import ScanReadError
from spherelabel.io import detect_format, read_scans


def ptx_block(local: np.ndarray, pose: np.ndarray, cols: int, rows: int, rgb: bool = False) -> str:
    """One PTX scan: header (row-vector transform, translation in the last row) and points."""
    m = np.eye(4)
    m[:3, :3] = pose[:3, :3].T
    m[3, :3] = pose[:3, 3]
    head = [str(cols), str(rows), " ".join(map(str, pose[:3, 3]))]
    head += [" ".join(map(str, pose[:3, i])) for i in range(3)]
    head += [" ".join(f"{v:.10g}" for v in row) for row in m]
    intensity = np.linspace(0, 1, len(local))
    values = [local, intensity[:, None]]
    if rgb:
        values.append(np.tile([10, 20, 30], (len(local), 1)))
    body = np.hstack(values)
    lines = [" ".join(f"{v:.6f}" for v in row) for row in body]
    return "\n".join(head + lines) + "\n"


def rotation_z(deg: float, t: tuple[float, float, float]) -> np.ndarray:
    a = np.radians(deg)
    pose = np.eye(4)
    pose[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    pose[:3, 3] = t
    return pose


def test_two_scans_with_poses_and_missing_returns(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    a = rng.uniform(-5, 5, (12, 3))
    a[3] = 0.0  # missing return
    b = rng.uniform(-5, 5, (6, 3))
    pose_a, pose_b = rotation_z(0, (0, 0, 0)), rotation_z(30, (100.0, -50.0, 2.0))
    path = tmp_path / "site.ptx"
    path.write_text(ptx_block(a, pose_a, 4, 3) + ptx_block(b, pose_b, 2, 3, rgb=True))
    assert detect_format(path) == "ptx"
    first, second = read_scans(path)
    assert len(first) == 11 and first.report.points_in_file == 12
    assert any("scanner origin" in note for note in first.report.notes)
    np.testing.assert_allclose(second.pose, pose_b, atol=1e-9)
    np.testing.assert_allclose(second.scanner_xyz(), b, atol=1e-5)
    np.testing.assert_allclose(second.world_xyz(), b @ pose_b[:3, :3].T + pose_b[:3, 3], atol=1e-5)
    np.testing.assert_array_equal(second.rgb, np.tile([10, 20, 30], (6, 1)))
    np.testing.assert_array_equal(second.fields["column_index"], [0, 0, 0, 1, 1, 1])
    np.testing.assert_array_equal(second.fields["row_index"], [0, 1, 2, 0, 1, 2])


def test_truncated_ptx(tmp_path: Path) -> None:
    text = ptx_block(np.ones((6, 3)), np.eye(4), 2, 3)
    path = tmp_path / "cut.ptx"
    path.write_text("\n".join(text.splitlines()[:-2]) + "\n")
    with pytest.raises(ScanReadError, match="truncated"):
        read_scans(path)


def test_wrong_ptx_header(tmp_path: Path) -> None:
    path = tmp_path / "bad.ptx"
    path.write_text("columns\n3\n" + "0 0 0\n" * 8)
    with pytest.raises(ScanReadError, match="PTX scan header"):
        read_scans(path)
