"""Format detection, the scanner origin and pose rules shared by every reader."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from spherelabel.errors import ScanReadError, UnknownFormatError
from spherelabel.io import detect_format, read_scan, read_scans, write_scan
from spherelabel.scan import Scan

from .test_io_ptx import ptx_block, rotation_z


@pytest.mark.parametrize(
    ("name", "fmt"),
    [
        ("a.ply", "ply"),
        ("a.LAZ", "las"),
        ("a.las", "las"),
        ("a.e57", "e57"),
        ("a.ptx", "ptx"),
        ("a.bin", "kitti"),
        ("a.csv", "text"),
        ("a.xyz", "text"),
        ("a.npz", "npz"),
    ],
)
def test_detect_by_suffix(name: str, fmt: str) -> None:
    assert detect_format(name) == fmt


def test_detect_by_content(tmp_path: Path) -> None:
    scan = Scan(xyz=np.random.default_rng(0).uniform(1, 2, (20, 3)))
    for suffix, fmt in ((".ply", "ply"), (".laz", "las"), (".npz", "npz")):
        written = write_scan(scan, tmp_path / f"s{suffix}")
        renamed = written.rename(tmp_path / f"mystery_{fmt}")
        assert detect_format(renamed) == fmt
        assert len(read_scan(renamed)) == 20
    with pytest.raises(UnknownFormatError, match="unknown format 'foo'"):
        read_scan(tmp_path / "mystery_ply", fmt="foo")


def test_txt_detection(tmp_path: Path) -> None:
    four = tmp_path / "four.txt"
    four.write_text("1 2 3 4\n")
    assert detect_format(four) == "text"
    seven = tmp_path / "seven.txt"
    seven.write_text("1 2 3 4 5 6 7\n")
    assert detect_format(seven) == "semantic3d"


def test_pose_argument_and_with_pose(tmp_path: Path) -> None:
    local = np.random.default_rng(1).uniform(-5, 5, (50, 3))
    pose = rotation_z(45, (300_000.0, 4_000_000.0, 20.0))
    world = local @ pose[:3, :3].T + pose[:3, 3]
    path = tmp_path / "w.npz"
    np.savez(path, xyz=world)
    scan = read_scan(path, pose=pose)
    np.testing.assert_array_equal(scan.offset, pose[:3, 3])  # origin = scanner position
    np.testing.assert_allclose(scan.scanner_xyz(), local, atol=1e-5)
    plain = read_scan(path)
    np.testing.assert_allclose(plain.with_pose(pose).scanner_xyz(), local, atol=2e-3)
    np.testing.assert_array_equal(plain.pose, np.eye(4))  # without a pose the scanner is at 0


def test_multi_scan_rules(tmp_path: Path) -> None:
    path = tmp_path / "two.ptx"
    block = ptx_block(np.ones((4, 3)), np.eye(4), 2, 2)
    path.write_text(block + block)
    assert len(read_scans(path)) == 2
    with pytest.raises(ScanReadError, match="holds 2 scans"):
        read_scan(path)
    with pytest.raises(ScanReadError, match="pose= given"):
        read_scans(path, pose=np.eye(4))


def test_pose_far_from_points_falls_back_to_their_mean(tmp_path: Path) -> None:
    world = np.random.default_rng(2).uniform(0, 10, (30, 3)) + 1e6
    path = tmp_path / "far.npz"
    np.savez(path, xyz=world, pose=np.eye(4))
    scan = read_scan(path)
    assert np.abs(scan.world_xyz() - world).max() < 1e-3
    assert any("km from the points" in note for note in scan.report.notes)


def test_pose_must_be_rigid(tmp_path: Path) -> None:
    path = tmp_path / "p.npz"
    np.savez(path, xyz=np.ones((5, 3)) + np.arange(5)[:, None])
    with pytest.raises(ScanReadError, match="pose= argument is not a 4×4 rotation"):
        read_scan(path, pose=np.diag([2.0, 1.0, 1.0, 1.0]))
    with pytest.raises(ScanReadError, match="pose= argument"):
        read_scan(path, pose=np.eye(3))
    np.savez(path, xyz=np.ones((5, 3)), pose=np.full((4, 4), np.nan))
    with pytest.raises(ScanReadError, match="scanner pose in the file"):
        read_scan(path)
