"""Virtual spheres: the point count follows from the step alone; layers are sampled by angle."""

from __future__ import annotations

import math

import numpy as np
import pytest
from plyfile import PlyData

from spherelabel.errors import ConfigError
from spherelabel.projection import GridParams, angles, pixel_of, project
from spherelabel.render import render_labels
from spherelabel.schemas import load_schema
from spherelabel.spheres import SphereParams, sphere_angles, virtual_sphere, write_sphere_ply

GRID = GridParams(step_v_deg=0.5, step_h_deg=0.5)


def column_layer(grid: GridParams) -> np.ndarray:
    """(H, W, 3) uint8 RGB that encodes each pixel's row and column."""
    h, w = grid.shape
    rows, cols = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    return np.stack([rows % 256, cols % 256, cols // 256], axis=-1).astype(np.uint8)


@pytest.mark.parametrize("step", [1.0, 0.5, 2.0, 0.7, 5.0])
def test_point_count_follows_from_the_step_alone(step: float) -> None:
    params = SphereParams(step_deg=step)
    expected = math.ceil(135 / step - 1e-9) * math.ceil(360 / step - 1e-9)
    assert params.count == expected
    valid = np.ones(GRID.shape, bool)
    sphere = virtual_sphere(column_layer(GRID), valid, GRID, params)
    assert sphere.grid_points == expected == len(sphere)  # nothing void here
    # another grid (another "scan") gives the same count at the same step
    other = GridParams(step_v_deg=0.25, step_h_deg=0.25)
    assert (
        len(virtual_sphere(column_layer(other), np.ones(other.shape, bool), other, params))
        == expected
    )


def test_one_degree_sphere_matches_the_paper() -> None:
    assert SphereParams(step_deg=1.0).count == 48_600  # paper: ~48 K points at 1°, 45–180°


def test_void_pixels_are_dropped_and_colours_come_from_the_pixel_at_the_angles() -> None:
    layer = column_layer(GRID)
    valid = np.ones(GRID.shape, bool)
    valid[:, : GRID.shape[1] // 2] = False  # half the azimuths have no return
    params = SphereParams(step_deg=1.0, radius_m=2.5)
    sphere = virtual_sphere(layer, valid, GRID, params)
    assert 0.45 * params.count < len(sphere) < 0.55 * params.count
    np.testing.assert_allclose(np.linalg.norm(sphere.xyz, axis=1), 2.5, rtol=1e-5)
    row, col = pixel_of(*sphere_angles(params), GRID)  # every grid point's pixel, row-major
    keep = valid[row, col]
    assert np.array_equal(np.c_[row, col][keep], sphere.pixel)
    assert np.array_equal(sphere.colors, layer[row[keep], col[keep]])
    # the points lie at their grid angles (1° centres sit on 0.5° pixel edges: compare angles)
    theta, phi = angles(sphere.xyz, GRID)
    want_theta, want_phi = (a[keep] for a in sphere_angles(params))
    assert np.allclose(theta, want_theta, atol=1e-5)
    assert np.allclose(np.angle(np.exp(1j * (phi - want_phi))), 0.0, atol=1e-5)
    assert len(virtual_sphere(layer, np.zeros(GRID.shape, bool), GRID, params)) == 0


def test_label_layer_sphere_and_summary() -> None:
    rng = np.random.default_rng(0)
    xyz = rng.normal(size=(5000, 3)).astype(np.float32) * [10, 10, 2]
    proj = project(xyz, GRID)
    mask = np.zeros(GRID.shape, np.uint8)
    mask[proj.winner >= 0] = 3
    rgb = render_labels(mask, load_schema("mangrove3d").palette())
    sphere = virtual_sphere(rgb, proj.winner >= 0, GRID, SphereParams(step_deg=2.0))
    assert np.all(sphere.colors == load_schema("mangrove3d").palette()[3])
    info = sphere.summary(len(xyz))
    assert info["grid_points"] == SphereParams(step_deg=2.0).count
    assert info["size_ratio"] == pytest.approx(5000 / len(sphere))


def test_inverted_grid_puts_the_sphere_upside_down() -> None:
    grid = GridParams(step_v_deg=1.0, step_h_deg=1.0, inverted=True)
    params = SphereParams(step_deg=3.0)
    sphere = virtual_sphere(column_layer(grid), np.ones(grid.shape, bool), grid, params)
    theta, _ = sphere_angles(params)
    assert np.allclose(sphere.xyz[:, 2], -np.cos(theta))  # zenith measured from -z


def test_ply_export_round_trips(tmp_path) -> None:
    sphere = virtual_sphere(
        column_layer(GRID), np.ones(GRID.shape, bool), GRID, SphereParams(step_deg=3)
    )
    path = write_sphere_ply(sphere, tmp_path / "sphere.ply")
    vertex = PlyData.read(str(path))["vertex"]
    assert vertex.count == len(sphere)
    assert np.allclose(np.c_[vertex["x"], vertex["y"], vertex["z"]], sphere.xyz)
    assert np.array_equal(np.c_[vertex["red"], vertex["green"], vertex["blue"]], sphere.colors)


def test_bad_inputs_raise_config_errors() -> None:
    with pytest.raises(ConfigError, match="grid"):
        virtual_sphere(np.zeros((3, 3, 3), np.uint8), np.ones((3, 3), bool), GRID)
    values = np.zeros(GRID.shape, np.float32)
    sphere = virtual_sphere(values, np.ones(GRID.shape, bool), GRID, SphereParams(step_deg=10))
    with pytest.raises(ConfigError, match="uint8"):
        write_sphere_ply(sphere, "unused.ply")
    with pytest.raises(ValueError):
        SphereParams(zenith_min_deg=100, zenith_max_deg=90)
