"""SemanticKITTI .bin + .label: remission, low-16-bit semantics mapped, instances, real frames."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from spherelabel.errors import LabelError, ScanReadError
from spherelabel.io import detect_format, read_scan
from spherelabel.scan import UNLABELLED
from tests.conftest import shared_file


def write_frame(folder: Path, n: int, semantic: np.ndarray | None) -> tuple[Path, np.ndarray]:
    rng = np.random.default_rng(5)
    points = np.column_stack([rng.uniform(-50, 50, (n, 3)), rng.uniform(0, 1, n)]).astype(
        np.float32
    )
    path = folder / "000042.bin"
    points.tofile(path)
    if semantic is not None:
        instance = np.arange(len(semantic), dtype=np.uint32)
        ((instance << 16) | semantic.astype(np.uint32)).astype("<u4").tofile(
            path.with_suffix(".label")
        )
    return path, points


def test_frame_round_trip(tmp_path: Path) -> None:
    semantic = np.array([40, 50, 70, 71, 10, 80, 0, 99] * 5)
    path, points = write_frame(tmp_path, 40, semantic)
    assert detect_format(path) == "kitti"
    scan = read_scan(path)
    np.testing.assert_array_equal(scan.world_xyz(), points[:, :3])
    np.testing.assert_array_equal(scan.intensity, points[:, 3])
    # semantickitti_small: road 40 -> Ground 1, building 50 -> 2, vegetation 70 -> 3, trunk 71 -> 4,
    # car 10 -> 5, pole 80 -> 6, unlabelled 0 -> 255, other-object 99 -> 7
    assert scan.labels is not None
    np.testing.assert_array_equal(scan.labels[:8], [1, 2, 3, 4, 5, 6, UNLABELLED, 7])
    np.testing.assert_array_equal(scan.fields["instance"], np.arange(40))
    assert scan.schema == "semantickitti_small"


def test_truncated_bin(tmp_path: Path) -> None:
    path, _ = write_frame(tmp_path, 10, None)
    path.write_bytes(path.read_bytes()[:-3])
    with pytest.raises(ScanReadError, match="not a multiple of 16"):
        read_scan(path)


def test_label_count_mismatch(tmp_path: Path) -> None:
    path, _ = write_frame(tmp_path, 10, np.full(9, 40))
    with pytest.raises(LabelError, match="9 labels for 10 points"):
        read_scan(path)


@pytest.mark.parametrize("frame", ["000000", "000001"])
def test_real_frames(frame: str) -> None:
    scan = read_scan(shared_file(f"semantickitti/{frame}.bin"))
    assert 124_000 < len(scan) < 125_000
    assert scan.labels is not None and scan.schema == "semantickitti_small"
    present = set(np.unique(scan.labels).tolist())
    assert {1, 2, 3, 5} <= present  # ground, building, vegetation, vehicle
    assert (scan.labels != UNLABELLED).mean() > 0.9
