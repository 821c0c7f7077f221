"""Scanner position: estimated from the points (registered scans), kept from the file, given;
merged plots and tiny clouds refused with the one-line hint."""

from __future__ import annotations

import numpy as np
import pytest

from spherelabel.errors import ScannerPoseError, SphereLabelError
from spherelabel.io import read_scan
from spherelabel.scan import Scan
from spherelabel.scanner_pose import (
    HINT,
    check_position,
    estimate_scanner_position,
    parse_position,
    resolve_scanner_pose,
)
from spherelabel.synthetic import SynthParams, generate_plot, generate_scan
from tests.conftest import shared_file

UTM = np.array([512_345.0, 6_543_210.0, 123.0])
COARSE = {"step_v_deg": 0.5, "step_h_deg": 0.45}  # 4x fewer beams than the default: fast scans


def rotation(yaw_deg: float, roll_deg: float = 1.0, pitch_deg: float = 0.5) -> np.ndarray:
    """(3, 3) rotation: yaw about z after a small tilt (roll about x, pitch about y)."""
    a, r, p = np.radians([yaw_deg, roll_deg, pitch_deg])
    rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    rx = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
    ry = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
    return rz @ rx @ ry


def registered(scanner_frame: np.ndarray, shift: np.ndarray, yaw_deg: float = 30.0) -> Scan:
    """The scan rotated and moved to ``shift`` as a registered export holds it: no pose, the
    offset the reader would pick (the mean rounded to whole kilometres)."""
    world = scanner_frame.astype(np.float64) @ rotation(yaw_deg).T + shift
    offset = np.round(world.mean(axis=0) / 1000) * 1000
    return Scan(xyz=(world - offset).astype(np.float32), offset=offset, name="registered")


@pytest.fixture(scope="module")
def riegl() -> Scan:
    return read_scan(shared_file("tls/rtls_riegl_vz400i_single_scan.laz"))


@pytest.fixture(scope="module")
def merged() -> Scan:
    """A forest plot scanned from two tripods 9 m apart, merged without any pose."""
    scans = generate_plot("forest", 3, np.array([[0.0, 0.0], [8.0, 4.0]]), SynthParams(**COARSE))
    world = np.concatenate([s.world_xyz() for s in scans])
    shift = UTM - world.mean(axis=0).round()
    return Scan(xyz=(world + shift - UTM).astype(np.float32), offset=UTM, name="merged")


def test_riegl_in_utm_rotated_and_tilted_lands_within_20_cm(riegl: Scan) -> None:
    scan = registered(riegl.scanner_xyz(), UTM)
    estimate = estimate_scanner_position(scan)
    assert estimate.convincing, estimate.reason
    assert np.linalg.norm(estimate.position - UTM) < 0.2
    assert estimate.position.dtype == np.float64 and estimate.position.shape == (3,)
    assert estimate.seconds > 0 and estimate.evaluations > 10


def test_resolve_estimates_a_registered_scan_and_projects_it_from_there(riegl: Scan) -> None:
    scan = registered(riegl.scanner_xyz(), UTM, yaw_deg=-75.0)
    assert scan.pose_provenance is None
    resolved = resolve_scanner_pose(scan)
    assert resolved.pose_provenance == "estimated"
    assert resolved.pose_estimate is not None and resolved.pose_estimate["convincing"]
    np.testing.assert_allclose(resolved.pose[:3, :3], np.eye(3))
    assert np.linalg.norm(resolved.scanner_position - UTM) < 0.2
    # seen from the estimate, ranges are the scan's own (1-15 m), not 6.5e6 m
    ranges = np.linalg.norm(resolved.scanner_xyz(), axis=1)
    assert ranges.min() > 0.9 and ranges.max() < 16
    assert any("estimated" in note for note in resolved.report.notes)


@pytest.mark.parametrize("preset", ["mangrove", "forest", "urban"])
def test_synthetic_scans_moved_off_origin(preset: str) -> None:
    scanner = np.array([431_000.5, 5_012_345.25, 87.0])
    scan = generate_scan(preset, 1, SynthParams(**COARSE))
    moved = registered(scan.scanner_xyz(), scanner, yaw_deg=110.0)
    estimate = estimate_scanner_position(moved)
    assert estimate.convincing, estimate.reason
    assert np.linalg.norm(estimate.position - scanner) < 0.25


def test_a_merged_two_position_plot_is_refused(merged: Scan) -> None:
    estimate = estimate_scanner_position(merged)
    assert not estimate.convincing
    assert "merged" in estimate.reason
    with pytest.raises(ScannerPoseError) as info:
        resolve_scanner_pose(merged)
    message = str(info.value)
    assert "\n" not in message
    assert message.endswith(f"; {HINT}")
    assert HINT == "give the scanner position: --scanner-position X,Y,Z (API: scanner_position)"
    assert isinstance(info.value, SphereLabelError)


def test_a_given_position_wins_and_is_checked(merged: Scan) -> None:
    station = UTM + [0.3, -0.2, 1.6]
    resolved = resolve_scanner_pose(merged, given=[*station])
    assert resolved.pose_provenance == "given"
    np.testing.assert_allclose(resolved.scanner_position, station)
    with pytest.raises(ScannerPoseError, match="km from the points"):
        resolve_scanner_pose(merged, given=[0.0, 0.0, 0.0])  # forgot the UTM offset


def test_scanner_frame_files_keep_their_origin(riegl: Scan) -> None:
    assert riegl.pose_provenance is None  # the LAZ holds no pose
    check = check_position(riegl, riegl.scanner_position)
    assert check.convincing, check.reason
    resolved = resolve_scanner_pose(riegl)
    assert resolved.pose_provenance == "file"
    np.testing.assert_array_equal(resolved.pose, riegl.pose)


def test_a_pose_from_the_file_is_kept() -> None:
    rng = np.random.default_rng(0)
    scan = Scan(xyz=rng.normal(size=(100, 3)), pose_provenance="file")
    assert resolve_scanner_pose(scan) is scan


def test_few_points_keep_an_origin_among_them_else_refuse() -> None:
    rng = np.random.default_rng(1)
    around = Scan(xyz=rng.uniform(-5, 5, size=(100, 3)))
    assert resolve_scanner_pose(around).pose_provenance == "file"
    away = Scan(xyz=rng.uniform(-5, 5, size=(100, 3)), offset=UTM)
    with pytest.raises(ScannerPoseError, match="too few"):
        resolve_scanner_pose(away)


def test_the_estimate_is_deterministic(merged: Scan) -> None:
    a = estimate_scanner_position(merged, seed=4)
    b = estimate_scanner_position(merged, seed=4)
    np.testing.assert_array_equal(a.position, b.position)
    assert a.score == b.score


@pytest.mark.parametrize("text", ["1,2", "1,2,x", "nan,1,2", "1,2,3,4", ""])
def test_bad_positions_are_one_line_errors(text: str) -> None:
    with pytest.raises(ScannerPoseError, match="three finite numbers"):
        parse_position(text)


def test_parse_position_accepts_text_and_numbers() -> None:
    np.testing.assert_array_equal(parse_position("512345.5, 6543210, 12"), [512345.5, 6543210, 12])
    np.testing.assert_array_equal(parse_position([1, 2, 3]), [1.0, 2.0, 3.0])
