"""Delimited text: header detection, column mappings, default layouts, bad rows."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from spherelabel.errors import ScanReadError
from spherelabel.io import read_scan

XYZ = np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.5], [-1.25, 0.5, 2.0]])


def test_csv_with_header(tmp_path: Path) -> None:
    path = tmp_path / "points.csv"
    path.write_text(
        "X,Y,Z,Intensity,label,gps_time\n1,2,3,10,1,0.5\n4,5,6.5,20,2,0.6\n-1.25,0.5,2,30,3,0.7\n"
    )
    scan = read_scan(path)
    np.testing.assert_allclose(scan.world_xyz(), XYZ)
    np.testing.assert_array_equal(scan.intensity, [10, 20, 30])
    np.testing.assert_array_equal(scan.labels, [1, 2, 3])
    np.testing.assert_allclose(scan.fields["gps_time"], [0.5, 0.6, 0.7])


def test_column_mapping_by_index_and_name(tmp_path: Path) -> None:
    path = tmp_path / "swapped.xyz"
    path.write_text("7 3 2 1\n8 6.5 5 4\n9 2 0.5 -1.25\n")
    scan = read_scan(path, columns={"x": 3, "y": 2, "z": 1, "intensity": 0})
    np.testing.assert_allclose(scan.world_xyz(), XYZ)
    np.testing.assert_array_equal(scan.intensity, [7, 8, 9])
    named = tmp_path / "named.csv"
    named.write_text("e;n;h;amp\n1;2;3;5\n4;5;6.5;5\n-1.25;0.5;2;5\n")
    scan = read_scan(named, columns={"x": "e", "y": "n", "z": "h", "reflectance": "amp"})
    np.testing.assert_allclose(scan.world_xyz(), XYZ)
    assert scan.intensity is not None


def test_default_layouts_and_cloudcompare_header(tmp_path: Path) -> None:
    path = tmp_path / "cc.txt"
    path.write_text("//X Y Z R G B\n1 2 3 255 0 0\n4 5 6.5 0 255 0\n-1.25 0.5 2 0 0 255\n")
    scan = read_scan(path, fmt="text")
    np.testing.assert_array_equal(scan.rgb, np.eye(3) * 255)
    plain = tmp_path / "plain.pts"
    plain.write_text("1\t2\t3\t0.1\n4\t5\t6.5\t0.2\n-1.25\t0.5\t2\t0.3\n")
    intensity = read_scan(plain).intensity
    assert intensity is not None
    np.testing.assert_allclose(intensity, np.array([0.1, 0.2, 0.3]), rtol=1e-6)


def test_bad_rows_name_the_line(tmp_path: Path) -> None:
    path = tmp_path / "bad.xyz"
    path.write_text("1 2 3\n4 5 6\n7 eight 9\n")
    with pytest.raises(ScanReadError, match="line 3"):
        read_scan(path)
    path.write_text("1 2 3\n4 5\n7 8 9\n")
    with pytest.raises(ScanReadError, match="line 2"):
        read_scan(path)


def test_mapping_errors(tmp_path: Path) -> None:
    path = tmp_path / "five.xyz"
    path.write_text("1 2 3 4 5\n")
    with pytest.raises(ScanReadError, match="cannot tell which is which"):
        read_scan(path)
    with pytest.raises(ScanReadError, match="has 5 columns"):
        read_scan(path, columns={"x": 0, "y": 1, "z": 9})
    with pytest.raises(ScanReadError, match="no column for z"):
        read_scan(path, columns={"x": 0, "y": 1})


def test_columns_imply_text(tmp_path: Path) -> None:
    path = tmp_path / "seven.txt"  # 7 columns: Semantic3D unless a mapping says otherwise
    path.write_text("0 1 2 3 4 5 6\n1 2 3 4 5 6 7\n")
    scan = read_scan(path, columns={"x": 6, "y": 5, "z": 4})
    np.testing.assert_allclose(scan.world_xyz(), [[6, 5, 4], [7, 6, 5]])
    with pytest.raises(ScanReadError, match="columns= applies to delimited text"):
        read_scan(path, fmt="semantic3d", columns={"x": 0, "y": 1, "z": 2})
