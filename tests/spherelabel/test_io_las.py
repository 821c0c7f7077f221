"""LAS/LAZ: round trips, 1 mm at a 10^6 m offset, foreign files, the real scans."""

from __future__ import annotations

from pathlib import Path

import laspy
import numpy as np
import pytest

from spherelabel.io import read_scan, write_scan
from spherelabel.scan import UNLABELLED, Scan
from tests.conftest import shared_file

WKT = 'PROJCS["WGS 84 / UTM zone 32N",GEOGCS["WGS 84"],UNIT["metre",1]]'


def sample_scan(n: int = 400, offset: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> Scan:
    rng = np.random.default_rng(2)
    labels = rng.integers(0, 6, n).astype(np.uint8)
    labels[:7] = UNLABELLED
    return Scan(
        xyz=rng.uniform(-30, 30, (n, 3)),
        offset=np.array(offset),
        intensity=rng.integers(0, 4000, n).astype(np.float32),
        rgb=rng.integers(0, 256, (n, 3), dtype=np.uint8),
        labels=labels,
        fields={
            "return_number": rng.integers(1, 3, n).astype(np.uint8),
            "number_of_returns": np.full(n, 2, np.uint8),
            "row_index": rng.integers(0, 1000, n).astype(np.int32),
        },
        schema="mangrove3d",
        crs=WKT,
    )


@pytest.mark.parametrize("suffix", [".las", ".laz"])
def test_round_trip(tmp_path: Path, suffix: str) -> None:
    scan = sample_scan()
    pose = np.eye(4)
    pose[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    pose[:3, 3] = [2.0, 3.0, 1.5]
    scan = scan.with_pose(pose)
    path = write_scan(scan, tmp_path / f"out{suffix}")
    assert laspy.read(path).header.are_points_compressed == (suffix == ".laz")
    back = read_scan(path)
    assert np.abs(back.world_xyz() - scan.world_xyz()).max() <= 0.0005 + 1e-6
    np.testing.assert_array_equal(back.pose, pose)
    np.testing.assert_array_equal(back.intensity, scan.intensity)
    np.testing.assert_array_equal(back.rgb, scan.rgb)
    np.testing.assert_array_equal(back.labels, scan.labels)  # 255 survives: point format 6/7
    for key, values in scan.fields.items():
        np.testing.assert_array_equal(back.fields[key], values)
    assert back.schema == "mangrove3d"
    assert back.crs == WKT


def test_float_intensity_is_kept_exactly(tmp_path: Path) -> None:
    scan = sample_scan()
    scan.intensity = np.linspace(0.1, 0.9, len(scan), dtype=np.float32)
    path = write_scan(scan, tmp_path / "float.laz")
    raw = laspy.read(path)
    assert raw.intensity.max() == 65535  # scaled into the standard field for other viewers
    np.testing.assert_array_equal(read_scan(path).intensity, scan.intensity)


def test_millimetre_at_a_million_metres(tmp_path: Path) -> None:
    scan = sample_scan(offset=(1_000_000.123, 2_000_000.456, 100.0))
    back = read_scan(write_scan(scan, tmp_path / "geo.laz"))
    assert np.abs(back.world_xyz() - scan.world_xyz()).max() < 1e-3
    np.testing.assert_allclose(back.offset, scan.offset)  # header offset = origin when no pose


def foreign_las(path: Path, classification: np.ndarray, offset: float = 0.0) -> np.ndarray:
    """A LAS 1.2 file as other software writes it (point format 3, no SphereLabel VLR)."""
    n = len(classification)
    header = laspy.LasHeader(version="1.2", point_format=3)
    header.scales = [0.01, 0.01, 0.01]
    header.offsets = [offset, offset, 0.0]
    las = laspy.LasData(header)
    xyz = np.random.default_rng(3).uniform(-10, 10, (n, 3)) + [offset, offset, 0.0]
    las.x, las.y, las.z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    las.classification = classification
    las.intensity = np.arange(n, dtype=np.uint16)
    las.write(path)
    return xyz


def test_foreign_file_classification(tmp_path: Path) -> None:
    path = tmp_path / "foreign.las"
    foreign_las(path, np.zeros(50, np.uint8))
    scan = read_scan(path)
    assert scan.labels is None
    assert any("never classified" in note for note in scan.report.notes)
    foreign_las(path, np.array([2, 5] * 25, np.uint8))
    np.testing.assert_array_equal(read_scan(path).labels, [2, 5] * 25)


def test_header_offset_is_the_origin_without_pose(tmp_path: Path) -> None:
    path = tmp_path / "utm.las"
    xyz = foreign_las(path, np.zeros(30, np.uint8), offset=500_000.0)
    scan = read_scan(path)
    np.testing.assert_array_equal(scan.offset, [500_000.0, 500_000.0, 0.0])
    assert np.abs(scan.world_xyz() - xyz).max() < 0.006  # 1 cm file scale


def test_real_riegl_scan() -> None:
    scan = read_scan(shared_file("tls/rtls_riegl_vz400i_single_scan.laz"))
    assert len(scan) == 1_046_843
    assert scan.report.points_in_file == 1_046_843
    assert scan.fields["return_number"].max() > 1
    assert scan.fields["number_of_returns"].max() > 1
    assert scan.intensity is None  # 0 everywhere in this file
    assert np.linalg.norm(scan.scanner_xyz(), axis=1).max() < 16


def test_real_treeiso_scan() -> None:
    scan = read_scan(shared_file("tls/treeiso_lodgepole_pine_plot.laz"))
    assert len(scan) == 1_544_202
    assert scan.intensity is not None
    assert scan.intensity.min() >= 0 and scan.intensity.max() <= 255 and scan.intensity.max() > 0


def test_unlabelled_scan_stays_unlabelled(tmp_path: Path) -> None:
    scan = sample_scan()
    scan.labels = None
    back = read_scan(write_scan(scan, tmp_path / "plain.laz"))
    assert back.labels is None and not back.report.notes
