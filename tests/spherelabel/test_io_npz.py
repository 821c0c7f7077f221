"""NPZ: lossless round trip, documented keys, float64 world coordinates, no pickles."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from spherelabel.errors import LabelError, ScanReadError
from spherelabel.io import read_scan, write_scan
from spherelabel.scan import Scan


def test_round_trip_is_lossless(tmp_path: Path) -> None:
    rng = np.random.default_rng(6)
    n = 300
    pose = np.eye(4)
    pose[:3, 3] = [1_000_000.0, 2_000_000.0, 50.0]
    scan = Scan(
        xyz=rng.uniform(-30, 30, (n, 3)),
        offset=pose[:3, 3],
        pose=pose,
        intensity=rng.uniform(0, 1, n).astype(np.float32),
        rgb=rng.integers(0, 256, (n, 3), dtype=np.uint8),
        labels=rng.integers(0, 4, n).astype(np.uint8),
        fields={"row_index": np.arange(n, dtype=np.int32)},
        name="station7",
        crs="EPSG:25832",
        schema="mangrove3d",
    )
    back = read_scan(write_scan(scan, tmp_path / "s.npz"))
    np.testing.assert_array_equal(back.xyz, scan.xyz)
    np.testing.assert_array_equal(back.offset, scan.offset)
    np.testing.assert_array_equal(back.pose, scan.pose)
    assert np.abs(back.world_xyz() - scan.world_xyz()).max() < 1e-3
    for key in ("intensity", "rgb", "labels"):
        np.testing.assert_array_equal(getattr(back, key), getattr(scan, key))
    np.testing.assert_array_equal(back.fields["row_index"], scan.fields["row_index"])
    assert (back.name, back.crs, back.schema) == ("station7", "EPSG:25832", "mangrove3d")


def test_float64_world_coordinates_without_pose(tmp_path: Path) -> None:
    world = np.random.default_rng(7).uniform(0, 20, (100, 3)) + [612_345.5, 5_123_456.25, 300.0]
    path = tmp_path / "world.npz"
    np.savez(path, xyz=world)
    scan = read_scan(path)
    assert np.abs(scan.world_xyz() - world).max() < 1e-3
    np.testing.assert_array_equal(scan.offset, [612_000.0, 5_123_000.0, 0.0])  # rounded mean (km)


def test_bad_npz_content(tmp_path: Path) -> None:
    path = tmp_path / "bad.npz"
    np.savez(path, points=np.zeros((3, 3)))
    with pytest.raises(ScanReadError, match="no 'xyz'"):
        read_scan(path)
    np.savez(path, xyz=np.ones((3, 3)), labels=np.zeros(2, np.uint8))
    with pytest.raises(LabelError):
        read_scan(path)
    np.savez(path, xyz=np.array([[1, 2, 3]], dtype=object))
    with pytest.raises(ScanReadError, match="object arrays"):
        read_scan(path)
