"""Synthetic TLS scans: determinism, geometry, labels, inverted sweep, georeferencing, CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from app.main import main
from spherelabel.errors import ConfigError
from spherelabel.io import read_scan
from spherelabel.projection import GridParams, angles, project
from spherelabel.scan import Scan
from spherelabel.schemas import load_schema
from spherelabel.synthetic import (
    PRESETS,
    SynthParams,
    beam_count,
    generate_plot,
    generate_scan,
    generate_scans,
)
from spherelabel.synthetic.mangrove import CANOPY_LAYER_M

COARSE = SynthParams(step_v_deg=1.0, step_h_deg=1.0)
MEDIUM = SynthParams(step_v_deg=0.5, step_h_deg=0.5)
SCHEMAS = {"mangrove": "mangrove3d", "forest": "forestsemantic", "urban": "semantic3d"}


@pytest.fixture(scope="module")
def mangrove() -> Scan:
    return generate_scan("mangrove", 7, MEDIUM)


def _array(value: np.ndarray | None) -> np.ndarray:
    assert value is not None
    return value


def _same(a: Scan, b: Scan) -> bool:
    arrays: list[tuple[np.ndarray | None, np.ndarray | None]] = [
        (a.xyz, b.xyz),
        (a.labels, b.labels),
        (a.intensity, b.intensity),
        (a.fields["row_index"], b.fields["row_index"]),
        (a.fields["column_index"], b.fields["column_index"]),
    ]
    return all(np.array_equal(_array(x), _array(y)) for x, y in arrays)


def test_same_seed_gives_identical_arrays() -> None:
    a, b = generate_scan("mangrove", 3, COARSE), generate_scan("mangrove", 3, COARSE)
    assert _same(a, b)
    assert not np.array_equal(generate_scan("mangrove", 4, COARSE).xyz[:100], a.xyz[:100])


def test_generate_scans_are_consecutive_seeds() -> None:
    scans = generate_scans(2, 5, "urban", COARSE)
    assert [s.name for s in scans] == ["synth_urban_0005", "synth_urban_0006"]
    assert _same(scans[1], generate_scan("urban", 6, COARSE))


@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_every_class_of_the_preset_and_no_void(preset: str) -> None:
    scan = generate_scan(preset, 0, MEDIUM)
    schema = load_schema(SCHEMAS[preset])
    assert scan.schema == schema.name
    schema.check_labels(_array(scan.labels))
    present = set(np.unique(_array(scan.labels)).tolist())
    assert present == set(range(1, schema.num_classes)), f"{preset}: classes {present}"


def test_ranges_and_beam_grid(mangrove: Scan) -> None:
    r = np.linalg.norm(mangrove.scanner_xyz().astype(np.float64), axis=1)
    assert r.max() <= 50.0 + 0.05 and r.min() >= 0.3 - 0.05
    theta, _ = angles(mangrove.scanner_xyz())
    assert np.degrees(theta).min() >= 45.0 - 0.1
    rows, cols = mangrove.fields["row_index"], mangrove.fields["column_index"]
    assert rows.min() >= 0 and rows.max() < 270 and cols.min() >= 0 and cols.max() < 720
    beam_theta = 45.0 + (rows + 0.5) * 0.5
    assert np.abs(np.degrees(theta) - beam_theta).max() < 0.5


def test_ground_is_lowest_and_canopy_in_its_layer(mangrove: Scan) -> None:
    xyz = mangrove.xyz.astype(np.float64)
    labels = _array(mangrove.labels)
    base = -PRESETS["mangrove"].scanner_height_m
    cell = np.floor(xyz[:, :2]).astype(np.int64)
    key = (cell[:, 0] + 1000) * 2000 + cell[:, 1] + 1000
    order = np.lexsort((xyz[:, 2], key))
    first = order[np.flatnonzero(np.r_[True, np.diff(key[order]) != 0])]
    with_ground = np.isin(key[first], key[labels == 1])
    # where a 1 m cell has ground returns, its lowest point is ground
    assert np.mean(labels[first[with_ground]] == 1) > 0.95
    canopy_height = xyz[labels == 3, 2] - base
    lo, hi = CANOPY_LAYER_M
    assert canopy_height.min() >= lo - 0.1 and canopy_height.max() <= hi + 0.1
    roots_height = xyz[labels == 4, 2] - base
    assert np.percentile(roots_height, 99) < 3.0


def test_stems_are_tall_narrow_clusters(mangrove: Scan) -> None:
    stem = mangrove.xyz[mangrove.labels == 2].astype(np.float64)
    cell = np.floor(stem[:, :2] / 0.5).astype(np.int64)
    _, inverse, counts = np.unique(cell, axis=0, return_inverse=True, return_counts=True)
    z_min = np.full(len(counts), np.inf)
    z_max = np.full(len(counts), -np.inf)
    np.minimum.at(z_min, inverse.ravel(), stem[:, 2])
    np.maximum.at(z_max, inverse.ravel(), stem[:, 2])
    busy = counts >= 20
    assert busy.sum() >= 10
    assert np.median((z_max - z_min)[busy]) > 1.0  # vertical extent, not flat patches


def test_default_beam_grid() -> None:
    assert beam_count(SynthParams()) == 540 * 1600


@pytest.mark.slow
def test_default_mangrove_scan_size_and_projection_density() -> None:
    scan = generate_scan("mangrove", 0)
    assert 600_000 <= len(scan) <= 900_000
    proj = project(scan.scanner_xyz(), GridParams())
    assert proj.grid.shape == (540, 1440)
    assert proj.outside_count == 0
    assert (proj.density > 1).mean() > 0.05  # more points than pixels in places
    assert (proj.density > 0).mean() > 0.9


def test_inverted_sweep_flips_zenith_and_projects_with_inverted_grid() -> None:
    upright = generate_scan("forest", 1, COARSE)
    inverted = generate_scan("forest", 1, COARSE.model_copy(update={"inverted": True}))
    up_theta = np.degrees(angles(upright.scanner_xyz())[0])
    inv_theta = np.degrees(angles(inverted.scanner_xyz())[0])
    assert up_theta.min() >= 45.0 - 0.1
    assert inv_theta.max() <= 135.0 + 0.1 and inv_theta.min() < 10.0
    assert np.mean(inv_theta < 90) > np.mean(up_theta < 90)
    proj = project(
        inverted.scanner_xyz(), GridParams(step_v_deg=1.0, step_h_deg=1.0, inverted=True)
    )
    assert proj.outside_count == 0
    # the blind cone below leaves an empty disc on the ground around the scanner
    ground = inverted.xyz[inverted.labels == 1]
    assert np.hypot(ground[:, 0], ground[:, 1]).min() > 0.8


def test_offset_georeferences_without_losing_precision() -> None:
    offset = (500_000.0, 4_000_000.0, 10.0)
    local = generate_scan("urban", 2, COARSE)
    geo = generate_scan("urban", 2, COARSE.model_copy(update={"offset": offset}))
    np.testing.assert_array_equal(local.xyz, geo.xyz)
    np.testing.assert_allclose(geo.pose[:3, 3], offset)
    np.testing.assert_allclose(geo.world_xyz() - offset, local.xyz, atol=1e-6)
    np.testing.assert_array_equal(geo.scanner_xyz(), local.scanner_xyz())


def test_plot_scans_share_one_world_frame() -> None:
    stations = np.array([[0.0, 0.0], [10.0, 3.0]])
    scans = generate_plot("forest", 4, stations, COARSE)
    assert [s.name for s in scans] == ["synth_forest_0004_st0", "synth_forest_0004_st1"]
    np.testing.assert_allclose(scans[1].offset, [10.0, 3.0, 0.0])
    # both see the same terrain: ground heights agree where their ground points meet
    g0 = scans[0].world_xyz()[scans[0].labels == 1]
    g1 = scans[1].world_xyz()[scans[1].labels == 1]
    from scipy.spatial import cKDTree

    dist, idx = cKDTree(g0[:, :2]).query(g1[:, :2], distance_upper_bound=0.05)
    close = np.isfinite(dist)
    assert close.sum() > 100
    assert np.median(np.abs(g1[close, 2] - g0[idx[close], 2])) < 0.05


def test_zenith_step_need_not_divide_the_span() -> None:
    params = SynthParams(step_v_deg=2.0, step_h_deg=2.0)
    assert params.ray_grid().shape == (68, 180)  # 135° / 2° = 67.5: a last partial row
    scan = generate_scan("urban", 0, params)
    assert scan.fields["row_index"].max() == 67
    assert np.degrees(angles(scan.scanner_xyz())[0]).max() <= 180.0


def test_bad_preset_and_grid_are_config_errors() -> None:
    with pytest.raises(ConfigError, match="unknown synthetic scene preset"):
        generate_scan("desert", 0, COARSE)
    with pytest.raises(ValueError, match="does not divide"):
        SynthParams(step_h_deg=0.7)
    with pytest.raises(ConfigError):
        generate_scans(0, 0)


def test_intensity_falls_with_range_and_water_is_dark(mangrove: Scan) -> None:
    r = np.linalg.norm(mangrove.xyz.astype(np.float64), axis=1)
    ground = mangrove.labels == 1
    intensity = _array(mangrove.intensity)
    near = intensity[ground & (r < 3)]
    far = intensity[ground & (r > 10)]
    assert np.median(near) > 1.5 * np.median(far)
    # near the scanner, water (reflectance 0.03) and mud (0.25) separate into two modes
    water = np.mean(near < 0.035 * 65535)
    mud = np.mean(near > 0.06 * 65535)
    assert 0.2 < water < 0.9 and mud > 0.1
    assert intensity.min() >= 0 and intensity.max() <= 65535


def test_cli_bad_scans_exits_2_with_one_line(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["synth", "--out", str(tmp_path), "--scans", "0"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--scans" in err


def test_cli_writes_readable_labelled_files(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    code = main(
        ["synth", "--out", str(tmp_path), "--scans", "2", "--seed", "9", "--preset", "urban"]
        + ["--format", "npz", "--step", "1.0", "--inverted"]
    )
    assert code == 0
    files = sorted(tmp_path.glob("*.npz"))
    assert [f.name for f in files] == ["synth_urban_0009.npz", "synth_urban_0010.npz"]
    back = read_scan(files[1])
    again = generate_scan("urban", 10, SynthParams(step_v_deg=1.0, step_h_deg=1.0, inverted=True))
    np.testing.assert_array_equal(back.labels, again.labels)
    np.testing.assert_allclose(back.world_xyz(), again.world_xyz(), atol=1e-6)
    assert back.schema == "semantic3d"
    assert len(capsys.readouterr().out.splitlines()) == 2
    manifest = json.loads((tmp_path / "synth.json").read_text())
    assert [s["seed"] for s in manifest["scans"]] == [9, 10]
    assert manifest["params"]["inverted"] is True and manifest["schema"] == "semantic3d"


def test_cli_bad_step_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert main(["synth", "--out", str(tmp_path), "--step", "0.7"]) == 2
    assert "does not divide" in capsys.readouterr().err


def test_anchor_plane_cast_matches_beam_count() -> None:
    from experiments.bench.synth_bench import plane_cast

    pts = plane_cast(COARSE, 1.5)
    assert 0 < len(pts) < beam_count(COARSE)
    np.testing.assert_allclose(pts[:, 2], -1.5, atol=1e-5)
    assert 30.0 < float(np.linalg.norm(pts, axis=1).max()) < 50.0
