"""Scan: precision at georeferenced offsets, pose handling, length checks."""

import numpy as np
import pytest

from spherelabel.errors import LabelError, ScanReadError
from spherelabel.scan import Scan


def test_scanner_frame_keeps_millimetres_at_large_offsets() -> None:
    rng = np.random.default_rng(0)
    world = rng.uniform(-30, 30, (1000, 3)) + np.array([512_345.678, 4_123_456.789, 12.3])
    scanner = np.array([512_340.0, 4_123_450.0, 11.0])
    offset = scanner  # readers subtract the scanner origin before casting to float32
    pose = np.eye(4)
    pose[:3, 3] = scanner
    scan = Scan(xyz=(world - offset).astype(np.float32), offset=offset, pose=pose)
    assert np.abs(scan.world_xyz() - world).max() < 1e-3
    assert np.abs(scan.scanner_xyz() - (world - scanner)).max() < 1e-3


def test_pose_rotation_is_applied() -> None:
    rot = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # scanner yawed 90°
    pose = np.eye(4)
    pose[:3, :3] = rot
    scan = Scan(xyz=np.array([[0.0, 2.0, 0.0]], dtype=np.float32), pose=pose)
    # a world point on +y lies on the scanner's +x axis
    assert np.allclose(scan.scanner_xyz(), [[2.0, 0.0, 0.0]], atol=1e-6)


def test_lengths_are_checked() -> None:
    xyz = np.zeros((3, 3), dtype=np.float32)
    with pytest.raises(LabelError):
        Scan(xyz=xyz, labels=np.zeros(2, dtype=np.uint8))
    with pytest.raises(ScanReadError):
        Scan(xyz=xyz, fields={"return_number": np.zeros(4)})


def test_subset_keeps_attributes_aligned() -> None:
    xyz = np.arange(12, dtype=np.float32).reshape(4, 3)
    scan = Scan(xyz=xyz, intensity=np.arange(4, dtype=np.float32), fields={"r": np.arange(4)})
    sub = scan.subset(np.array([True, False, True, False]))
    assert len(sub) == 2 and sub.intensity.tolist() == [0, 2] and sub.fields["r"].tolist() == [0, 2]
