"""Spherical projection: grid, both index maps, winners, wrap-around, outside points, real scans."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from pydantic import ValidationError
from scipy.stats import spearmanr

from spherelabel.errors import ConfigError
from spherelabel.projection import (
    GridParams,
    Projection,
    angles,
    pixel_angles,
    pixel_of,
    project,
    wrap_columns,
)
from tests.conftest import shared_file

coords = st.floats(-50, 50, allow_nan=False, width=32)
clouds = arrays(np.float32, st.tuples(st.integers(1, 300), st.just(3)), elements=coords)


def _direction(theta_deg: float, phi_deg: float, r: float = 5.0) -> list[float]:
    t, p = math.radians(theta_deg), math.radians(phi_deg)
    return [r * math.sin(t) * math.cos(p), r * math.sin(t) * math.sin(p), r * math.cos(t)]


def test_default_grid_is_the_papers() -> None:
    assert GridParams().shape == (540, 1440)
    assert GridParams(step_v_deg=0.5, step_h_deg=0.5).shape == (270, 720)


def test_bad_grid_is_rejected() -> None:
    with pytest.raises(ValidationError):
        GridParams(step_h_deg=0.7)  # does not divide 360
    with pytest.raises(ValidationError):
        GridParams(zenith_min_deg=120, zenith_max_deg=100)
    with pytest.raises(ConfigError, match="step_v_deg"):
        GridParams.parse({"step_v_deg": -1}, source="grid.toml")


@settings(max_examples=60, deadline=None)
@given(clouds)
def test_index_maps_are_consistent(xyz: np.ndarray) -> None:
    grid = GridParams(step_v_deg=2.0, step_h_deg=3.0, zenith_min_deg=30.0)
    h, w = grid.shape
    proj = project(xyz, grid)
    theta, phi = angles(xyz, grid)
    row, col = pixel_of(theta, phi, grid)
    np.testing.assert_array_equal(proj.pixel[:, 0], row)
    np.testing.assert_array_equal(proj.pixel[:, 1], col)
    inside = proj.inside
    # the paper's formulas, away from cell borders where rounding may differ by one cell
    i = np.floor((theta - math.radians(30.0)) / math.radians(2.0))
    j = np.floor(phi / math.radians(3.0))
    fi = (theta - math.radians(30.0)) / math.radians(2.0) - i
    fj = phi / math.radians(3.0) - j
    clear = inside & (fi > 1e-6) & (fi < 1 - 1e-6) & (fj > 1e-6) & (fj < 1 - 1e-6)
    np.testing.assert_array_equal(row[clear], i[clear])
    np.testing.assert_array_equal(col[clear], j[clear])
    assert ((row >= 0) & (row < h) & (col >= 0) & (col < w))[inside].all()
    assert (proj.pixel[~inside] == -1).all() and (proj.rank[~inside] == -1).all()
    # every inside point is counted once, point 0 included
    assert proj.density.sum() == inside.sum()
    if inside[0]:
        assert proj.density[row[0], col[0]] >= 1 and proj.rank[0] >= 0
    # the winner is the nearest point of its pixel (ties: the lower index), rank 0
    for p in np.flatnonzero(proj.winner.ravel() >= 0):
        members = np.flatnonzero(inside & (row * w + col == p))
        ranges = proj.range_m[members]
        best = members[np.lexsort((members, ranges))]
        assert proj.winner.flat[p] == best[0]
        np.testing.assert_array_equal(proj.rank[best], np.arange(len(best)))
        assert proj.winner_range.flat[p] == ranges.min()
    assert (proj.winner_range[proj.winner < 0] == 0).all()
    assert ((proj.density > 0) == (proj.winner >= 0)).all()


def test_azimuth_wraps_at_360() -> None:
    grid = GridParams()
    _, w = grid.shape
    xyz = np.array(
        [
            _direction(90, 359.99),  # just below 360°: last column
            _direction(90, 0.01),  # just above 0°: first column
            [1.0, -1e-30, 0.0],  # atan2 = -1e-30: mod 2π rounds to 2π, must be column 0
            [1.0, -0.0, 0.0],
        ],
        dtype=np.float32,
    )
    proj = project(xyz, grid)
    assert proj.pixel[:, 1].tolist() == [w - 1, 0, 0, 0]
    theta, phi = angles(xyz)
    assert (phi < 2 * math.pi).all() and (phi >= 0).all()
    assert wrap_columns(np.array([-1, w]), w).tolist() == [w - 1, 0]
    # an azimuth origin shifts the columns periodically
    shifted = project(xyz, GridParams(azimuth_origin_deg=90.0))
    assert shifted.pixel[:, 1].tolist() == [w - 1 - 360, 1080, 1080, 1080]


def test_outside_points_are_flagged_not_clipped() -> None:
    grid = GridParams()  # zenith 45–180°
    xyz = np.array(
        [
            _direction(30, 10),  # above the grid
            [0.0, 0.0, 0.0],  # at the scanner
            [np.nan, 1.0, 1.0],
            _direction(45.001, 10),  # first row
            [0.0, 0.0, -3.0],  # nadir: θ = 180° exactly, last row (closed range)
        ],
        dtype=np.float32,
    )
    proj = project(xyz, grid)
    assert proj.inside.tolist() == [False, False, False, True, True]
    assert proj.pixel[:3].tolist() == [[-1, -1]] * 3
    assert proj.pixel[3, 0] == 0 and proj.pixel[4, 0] == grid.shape[0] - 1
    assert proj.outside_count == 3
    assert proj.density.sum() == 2


def test_inverted_scanner_measures_zenith_from_minus_z() -> None:
    rng = np.random.default_rng(0)
    xyz = rng.normal(size=(500, 3)).astype(np.float32)
    flipped = xyz * np.array([1, 1, -1], dtype=np.float32)
    up = project(flipped, GridParams())
    down = project(xyz, GridParams(inverted=True))
    np.testing.assert_array_equal(up.pixel, down.pixel)
    np.testing.assert_array_equal(up.winner, down.winner)


def test_pixel_angles_round_trip() -> None:
    grid = GridParams(azimuth_origin_deg=-30.0)
    h, w = grid.shape
    rows, cols = np.meshgrid(np.arange(0, h, 7), np.arange(0, w, 11), indexing="ij")
    theta, phi = pixel_angles(rows.ravel(), cols.ravel(), grid)
    r, c = pixel_of(theta, phi, grid)
    np.testing.assert_array_equal(r, rows.ravel())
    np.testing.assert_array_equal(c, cols.ravel())


def test_riegl_scan_projects_with_plausible_density() -> None:
    from spherelabel.io import read_scan

    scan = read_scan(shared_file("tls/rtls_riegl_vz400i_single_scan.laz"))
    grid = GridParams(zenith_min_deg=25.0, zenith_max_deg=135.0)  # the scan covers 29–131°
    proj = project(scan.scanner_xyz(), grid)
    assert proj.inside.mean() == 1.0
    occupied = proj.density[proj.density > 0]
    # the scan is finer than 0.25° (~5 points per hit pixel); sky and gaps give no return
    assert 2.0 <= np.median(occupied) <= 10.0
    rows = slice(int((30 - 25) / 0.25), int((130 - 25) / 0.25))
    assert 0.2 < (proj.density[rows] > 0).mean() < 0.9
    assert proj.density[: int((28 - 25) / 0.25)].sum() == 0  # nothing above the 29° zenith
    assert 1.0 < proj.winner_range[proj.winner >= 0].mean() < 15.0


def test_structured_e57_grid_agrees_with_projection() -> None:
    from spherelabel.io import read_scan

    scan = read_scan(shared_file("structured/pumpAVisualReferenceImage.e57"))
    # the scanner's grid is ~0.0675° × 0.25° (1074 rows over 72.5°, 345 columns over 86°)
    grid = GridParams(step_v_deg=0.0675, step_h_deg=0.25, zenith_min_deg=60.0)
    proj = project(scan.scanner_xyz(), grid)
    assert proj.inside.all()
    row_index, col_index = scan.fields["row_index"], scan.fields["column_index"]
    row, col = proj.pixel[:, 0], proj.pixel[:, 1]
    # unwrap columns around the scan's azimuth sector before ranking
    _, w = grid.shape
    centre = np.median(col)
    col = (col - centre + w / 2) % w
    assert abs(spearmanr(row_index, row).correlation) > 0.999
    assert abs(spearmanr(col_index, col).correlation) > 0.999
    # same scanner row -> same projected row within a cell or two
    spread = [np.ptp(row[row_index == r]) for r in range(0, 1074, 37)]
    assert max(spread) <= 3


def test_stored_index_maps_rebuild_the_projection_stage3_needs() -> None:
    """What a projected folder stores (winner, pixel, winner range) gives back, for the same
    points, the maps back-projection reads: no second projection, the same labels."""
    from spherelabel.backproject import back_project

    rng = np.random.default_rng(3)
    xyz = rng.normal(size=(4000, 3)).astype(np.float32) * np.float32(5)
    xyz[:20] = 0  # r = 0: off the grid
    grid = GridParams(step_v_deg=4, step_h_deg=4)
    proj = project(xyz, grid)
    again = Projection.from_index_maps(proj.winner, proj.pixel, proj.winner_range, xyz, grid)
    assert (again.inside == proj.inside).all() and (again.density == proj.density).all()
    assert (again.rank[proj.rank == 0] == 0).all() and (again.rank[~proj.inside] == -1).all()
    assert np.allclose(again.range_m, proj.range_m, atol=1e-5, equal_nan=True)
    mask = rng.integers(0, 4, grid.shape, dtype=np.uint8)
    assert (back_project(mask, again, xyz).labels == back_project(mask, proj, xyz).labels).all()
    with pytest.raises(ValueError, match="do not fit"):
        Projection.from_index_maps(proj.winner, proj.pixel[:-1], proj.winner_range, xyz, grid)
