"""E57: every scan with its pose, row/column indices, invalid points, the real pump scan."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pye57

from spherelabel.io import read_scans
from tests.conftest import shared_file


def e57_scan(n: int, seed: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {
        "cartesianX": rng.uniform(-5, 5, n),
        "cartesianY": rng.uniform(-5, 5, n),
        "cartesianZ": rng.uniform(-2, 2, n),
        "intensity": rng.uniform(0, 1, n).astype(np.float32),
        "colorRed": rng.integers(0, 256, n).astype(np.uint8),
        "colorGreen": rng.integers(0, 256, n).astype(np.uint8),
        "colorBlue": rng.integers(0, 256, n).astype(np.uint8),
        "rowIndex": (np.arange(n) % 10).astype(np.uint16),
        "columnIndex": (np.arange(n) // 10).astype(np.uint16),
    }


def test_two_scans_with_poses(tmp_path: Path) -> None:
    path = tmp_path / "two.e57"
    first, second = e57_scan(300, 0), e57_scan(200, 1)
    half = np.sqrt(0.5)
    writer = pye57.E57(str(path), mode="w")
    writer.write_scan_raw(
        first, name="a", rotation=np.array([1.0, 0, 0, 0]), translation=np.zeros(3)
    )
    writer.write_scan_raw(
        second,
        name="b",
        rotation=np.array([half, 0, 0, half]),
        translation=np.array([10.0, 20.0, 1.0]),
    )
    writer.close()

    scans = read_scans(path)
    assert [s.name for s in scans] == ["two/scan0", "two/scan1"]
    assert [len(s) for s in scans] == [300, 200]
    b = scans[1]
    np.testing.assert_allclose(b.scanner_position, [10.0, 20.0, 1.0])
    np.testing.assert_allclose(b.pose[:3, :3], [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)
    local = np.column_stack([second[f"cartesian{a}"] for a in "XYZ"])
    np.testing.assert_allclose(b.scanner_xyz(), local, atol=1e-5)  # pose undone exactly
    expected_world = np.column_stack([10 - local[:, 1], 20 + local[:, 0], 1 + local[:, 2]])
    np.testing.assert_allclose(b.world_xyz(), expected_world, atol=1e-5)
    np.testing.assert_array_equal(b.fields["row_index"], second["rowIndex"])
    np.testing.assert_array_equal(b.fields["column_index"], second["columnIndex"])
    assert b.rgb is not None and b.intensity is not None
    np.testing.assert_array_equal(b.rgb[:, 0], second["colorRed"])
    np.testing.assert_allclose(b.intensity, second["intensity"])


def test_invalid_points_are_dropped(tmp_path: Path) -> None:
    path = tmp_path / "invalid.e57"
    data = e57_scan(100, 2)
    data["cartesianInvalidState"] = np.zeros(100, np.int8)
    data["cartesianInvalidState"][:10] = 2
    writer = pye57.E57(str(path), mode="w")
    writer.write_scan_raw(data)
    writer.close()
    (scan,) = read_scans(path)
    assert len(scan) == 90 and scan.name == "invalid"
    assert any("flagged invalid" in note for note in scan.report.notes)


def test_real_pump_scan() -> None:
    (scan,) = read_scans(shared_file("structured/pumpAVisualReferenceImage.e57"))
    assert len(scan) == 155_201
    assert scan.intensity is not None and scan.rgb is not None
    assert (scan.fields["row_index"].min(), scan.fields["row_index"].max()) == (0, 1073)
    assert (scan.fields["column_index"].min(), scan.fields["column_index"].max()) == (0, 344)
