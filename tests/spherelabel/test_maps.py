"""Feature maps and the feature cube on a small ray-cast scene: ground, trunk, wall, sky gap."""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest
from matplotlib.colors import rgb_to_hsv

from spherelabel.errors import ConfigError
from spherelabel.features import FeatureParams, PointFeatures, compute_features
from spherelabel.maps import (
    CUBE_FORMAT,
    FeatureCube,
    MapParams,
    build_cube,
    correlation,
    density_map,
    label_mask,
    normals_rgb,
)
from spherelabel.projection import GridParams, Projection, project
from spherelabel.scan import Scan
from spherelabel.stacks import ALL_STACKS, GROUPS, RAW_GROUPS

GRID = GridParams(step_v_deg=1.0, step_h_deg=1.0)
FEATURES = FeatureParams(radius=0.25)


def ray_cast_scene(step_deg: float = 0.5, seed: int = 0) -> Scan:
    """Scanner at the origin, 1.5 m above flat ground, a trunk (r 0.4 m) at x = 3 m, a round wall
    at 8 m with a gap (no return) at azimuth 200–240° above the horizon. Labels 1/2/3."""
    rng = np.random.default_rng(seed)
    zen, azi = np.meshgrid(
        np.radians(np.arange(46.0, 179.0, step_deg)), np.radians(np.arange(0.0, 360.0, step_deg))
    )
    zen = zen.ravel() + rng.uniform(0, math.radians(step_deg), zen.size)
    azi = azi.ravel() + rng.uniform(0, math.radians(step_deg), azi.size)
    d = np.stack([np.sin(zen) * np.cos(azi), np.sin(zen) * np.sin(azi), np.cos(zen)], axis=1)
    horiz = np.hypot(d[:, 0], d[:, 1])
    with np.errstate(divide="ignore", invalid="ignore"):
        t_ground = np.where(d[:, 2] < 0, -1.5 / d[:, 2], np.inf)
        t_wall = np.where(horiz > 1e-9, 8.0 / horiz, np.inf)
        b = d[:, 0] * 3.0
        disc = b * b - (horiz**2) * (9.0 - 0.16)
        t_trunk = np.where(disc >= 0, (b - np.sqrt(disc)) / horiz**2, np.inf)
    t_trunk[t_trunk <= 0] = np.inf
    gap = (np.degrees(azi) % 360 > 200) & (np.degrees(azi) % 360 < 240) & (d[:, 2] > 0)
    t_wall[gap] = np.inf
    t = np.stack([t_ground, t_trunk, t_wall], axis=1)
    which = np.argmin(t, axis=1)
    rng_m = t[np.arange(len(t)), which]
    keep = np.isfinite(rng_m)
    xyz = (d * rng_m[:, None])[keep].astype(np.float32)
    labels = (which[keep] + 1).astype(np.uint8)
    intensity = np.array([20.0, 80.0, 50.0])[which[keep]] + rng.normal(0, 2.0, keep.sum())
    return Scan(
        xyz=xyz,
        intensity=intensity.astype(np.float32),
        labels=labels,
        name="scene",
        source="synthetic",
        schema="mangrove3d",
    )


@pytest.fixture(scope="module")
def scene() -> tuple[Scan, Projection, PointFeatures]:
    scan = ray_cast_scene()
    xyz = scan.scanner_xyz()
    return scan, project(xyz, GRID), compute_features(xyz, FEATURES)


@pytest.fixture(scope="module")
def cube(scene: tuple[Scan, Projection, PointFeatures]) -> FeatureCube:
    scan, proj, feats = scene
    return build_cube(scan, proj, feats, feature_params=FEATURES, source_sha256="0" * 64)


def test_cube_holds_every_stack_channel_once(cube: FeatureCube) -> None:
    assert cube.data.dtype == np.float32
    assert cube.data.shape == (len(GROUPS) * 3, *GRID.shape)
    assert cube.channels == [c for g in GROUPS for c in GROUPS[g]]
    assert list(cube.manifest["stacks"]) == list(ALL_STACKS)
    assert cube.stack("IRZ_N3_CAP_PCA").shape == (12, *GRID.shape)
    np.testing.assert_array_equal(cube.stack("N3_CAP")[:3], cube.stack("N3"))


def test_preprocessed_maps_lie_in_range_and_void_is_zero(cube: FeatureCube) -> None:
    valid = cube.valid
    assert 0.05 < (~valid).mean() < 0.3  # the sky gap
    for group, names in cube.groups.items():
        for name in names:
            ch = cube.channel(name)
            assert np.isfinite(ch).all(), name
            assert np.all(ch[~valid] == 0), name
            if group not in RAW_GROUPS:
                assert ch[valid].min() >= 0.01 - 1e-6 and ch[valid].max() <= 1.0 + 1e-6, name


def test_only_requested_groups_are_stored(scene: tuple[Scan, Projection, PointFeatures]) -> None:
    scan, proj, feats = scene
    small = build_cube(scan, proj, feats, stacks=["IRZ"])
    assert small.channels == ["intensity", "range", "z_inv"]
    pca = build_cube(scan, proj, feats, stacks=["PCA"])
    assert pca.channels == ["pca1", "pca2", "pca3"]
    with pytest.raises(ConfigError):
        pca.stack("IRZ")
    with pytest.raises(ConfigError):
        build_cube(scan, proj, feats, stacks=["IRZ", "XYZ"])
    with pytest.raises(ConfigError, match="same scan"):
        build_cube(scan.subset(np.arange(10)), proj, feats)


def test_raw_maps_are_the_winning_point_values(
    scene: tuple[Scan, Projection, PointFeatures], cube: FeatureCube
) -> None:
    scan, proj, _ = scene
    assert scan.intensity is not None
    has = proj.winner >= 0
    w = proj.winner[has]
    np.testing.assert_allclose(cube.channel("range_raw")[has], proj.range_m[w], rtol=1e-6)
    np.testing.assert_allclose(cube.channel("range_raw"), proj.winner_range, rtol=1e-6)
    np.testing.assert_allclose(cube.channel("intensity_raw")[has], scan.intensity[w], rtol=1e-6)
    np.testing.assert_allclose(cube.channel("z_raw")[has], scan.xyz[w, 2], rtol=1e-6)


def test_z_inv_is_brightest_at_the_lowest_point(
    scene: tuple[Scan, Projection, PointFeatures], cube: FeatureCube
) -> None:
    z = cube.channel("z_raw")
    zinv = cube.channel("z_inv")
    valid = cube.valid
    low = np.unravel_index(np.argmin(np.where(valid, z, np.inf)), z.shape)
    high = np.unravel_index(np.argmax(np.where(valid, z, -np.inf)), z.shape)
    assert zinv[low] == pytest.approx(1.0) and zinv[high] == pytest.approx(0.01)
    # monotone: lower points never get a darker Z-inv
    order = np.argsort(z[valid])
    assert np.all(np.diff(zinv[valid][order]) <= 1e-6)


def test_n3_hue_follows_normal_azimuth_and_value_elevation() -> None:
    az = np.radians([0.0, 90.0, 180.0, 270.0, 45.0])
    el = np.radians([0.0, 30.0, -30.0, 60.0, 0.0])
    n = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=1)
    params = MapParams()
    rgb = normals_rgb(n.astype(np.float32), params)
    hsv = rgb_to_hsv((rgb - 0.01) / 0.99)
    np.testing.assert_allclose(hsv[:, 0], np.mod(az / (2 * np.pi), 1.0), atol=1e-5)
    np.testing.assert_allclose(hsv[:, 1], 0.6, atol=1e-5)
    np.testing.assert_allclose(hsv[:, 2], (el + np.pi / 2) / np.pi, atol=1e-5)
    # horizontal normal facing +x: hue 0 (red) at half value: v = 0.5, v(1 - s) = 0.2
    np.testing.assert_allclose(rgb[0], 0.01 + 0.99 * np.array([0.5, 0.2, 0.2]), atol=1e-6)
    missing = normals_rgb(np.full((1, 3), np.nan, np.float32), params)
    assert np.all(missing == 0.01)


def test_n3_of_the_scene_matches_its_surfaces(cube: FeatureCube) -> None:
    rgb = np.moveaxis(cube.stack("N3"), 0, -1)
    hsv = rgb_to_hsv(np.clip((rgb - 0.01) / 0.99, 0, 1))
    bottom = cube.valid[-5:]  # nadir rows: flat ground, normal up -> full value
    assert np.median(hsv[-5:, :, 2][bottom]) > 0.95


def test_cap_channels_match_point_features(
    scene: tuple[Scan, Projection, PointFeatures], cube: FeatureCube
) -> None:
    _, proj, feats = scene
    kappa = feats.cap()[:, 0]
    has = proj.winner >= 0
    raw = kappa[proj.winner[has]]
    got = cube.channel("curvature")[has]
    ok = np.isfinite(raw)
    order = np.argsort(raw[ok])
    assert np.all(np.diff(got[ok][order]) >= -1e-6)  # stretched and clipped, still monotone
    lo, hi = np.nanpercentile(raw, [2, 98])
    inner = ok & (raw > lo) & (raw < hi)
    np.testing.assert_allclose(got[inner], 0.01 + 0.99 * (raw[inner] - lo) / (hi - lo), atol=1e-4)


def test_statistical_stacks_are_finite_and_pca_decorrelated(cube: FeatureCube) -> None:
    for code in ("PCA", "MNF", "ICA"):
        block = cube.stack(code)
        assert block.shape == (3, *GRID.shape) and np.isfinite(block).all()
        assert block[:, cube.valid].std(axis=1).min() > 0.01
    stats = cube.manifest["statistics"]
    base = np.stack([cube.channel(c)[cube.valid] for g in ("IRZ", "N3", "CAP") for c in GROUPS[g]])
    scores = (base.T - np.array(stats["PCA"]["mean"])) @ np.array(stats["PCA"]["matrix"])
    corr = np.corrcoef(scores.T)
    assert np.abs(corr - np.eye(3)).max() < 0.05  # the fit subsample is all pixels here
    assert stats["ICA"]["converged"] in (True, False)


def test_fits_are_deterministic(scene: tuple[Scan, Projection, PointFeatures]) -> None:
    scan, proj, feats = scene
    params = MapParams(fit_samples=5000)
    a = build_cube(scan, proj, feats, stacks=["PCA", "MNF", "ICA"], params=params)
    b = build_cube(scan, proj, feats, stacks=["PCA", "MNF", "ICA"], params=params)
    np.testing.assert_array_equal(a.data, b.data)
    valid = int(a.valid.sum())
    assert valid > 5000  # so the fits saw the bounded sample, not every pixel
    for code in ("PCA", "MNF", "ICA"):
        assert a.manifest["statistics"][code]["fit_pixels"] == 5000
    assert a.manifest["maps"]["fit_samples"] == 5000 and a.manifest["maps"]["seed"] == 0


def _two_point_pixel() -> tuple[Scan, Projection]:
    """Two points in one pixel (ranges 2 and 4 m, intensities 10 and 30) and one alone."""
    d = np.array([0.6, 0.0, -0.8])
    xyz = np.array([2 * d, 4 * d, [0.0, 3.0, -1.0]], dtype=np.float32)
    scan = Scan(xyz=xyz, intensity=np.array([10.0, 30.0, 5.0], np.float32))
    return scan, project(scan.scanner_xyz(), GRID)


def test_winner_versus_mean_aggregation() -> None:
    scan, proj = _two_point_pixel()
    feats = compute_features(scan.scanner_xyz(), FEATURES)
    pix = tuple(proj.pixel[0])
    winner = build_cube(scan, proj, feats, stacks=["IRZ_raw"])
    mean = build_cube(scan, proj, feats, stacks=["IRZ_raw"], params=MapParams(aggregate="mean"))
    assert winner.channel("range_raw")[pix] == pytest.approx(2.0, rel=1e-6)
    assert mean.channel("range_raw")[pix] == pytest.approx(3.0, rel=1e-6)
    assert winner.channel("intensity_raw")[pix] == pytest.approx(10.0)
    assert mean.channel("intensity_raw")[pix] == pytest.approx(20.0)
    assert mean.manifest["maps"]["aggregate"] == "mean"


def test_mean_aggregation_of_the_scene_stays_in_range(
    scene: tuple[Scan, Projection, PointFeatures],
) -> None:
    scan, proj, feats = scene
    cube = build_cube(scan, proj, feats, stacks=["IRZ_N3_CAP"], params=MapParams(aggregate="mean"))
    v = cube.data[:, cube.valid]
    assert np.isfinite(v).all() and v.min() >= 0.01 - 1e-6 and v.max() <= 1 + 1e-6


def test_missing_intensity_gives_a_constant_map_and_a_note(
    scene: tuple[Scan, Projection, PointFeatures],
) -> None:
    scan, proj, feats = scene
    for intensity in (None, np.zeros(len(scan), np.float32)):
        dark = Scan(xyz=scan.xyz, intensity=intensity, name="dark")
        cube = build_cube(dark, proj, feats, stacks=["IRZ_raw", "IRZ", "MNF", "ICA"])
        ch = cube.channel("intensity")
        assert np.all(ch[cube.valid] == 1.0) and np.all(ch[~cube.valid] == 0)
        assert np.isfinite(cube.data).all()
        assert any("intensity" in note for note in cube.manifest["notes"])


def test_manifest_records_every_parameter(cube: FeatureCube) -> None:
    m = json.loads(json.dumps(cube.manifest))  # JSON-ready
    assert m["format"] == CUBE_FORMAT and m["shape"] == list(cube.data.shape)
    assert m["grid"] == GRID.model_dump()
    assert m["features"] == FEATURES.model_dump()
    assert m["maps"] == MapParams().model_dump()
    assert m["source"]["sha256"] == "0" * 64 and m["source"]["points"] > 0
    assert m["software"]["spherelabel"]
    assert m["groups"]["CAP"] == ["curvature", "linearity", "planarity"]
    assert m["valid_pixels"] == int(cube.valid.sum())


def test_correlation_matrix_is_symmetric_with_unit_diagonal(cube: FeatureCube) -> None:
    corr = correlation(cube)
    n = len(cube.channels)
    assert corr.shape == (n, n)
    np.testing.assert_allclose(corr, corr.T)
    np.testing.assert_array_equal(np.diag(corr), 1.0)
    assert np.abs(corr).max() <= 1.0
    i, j = cube.channels.index("range"), cube.channels.index("range_raw")
    assert corr[i, j] > 0.9


def test_label_mask_keeps_void_and_unlabelled(
    scene: tuple[Scan, Projection, PointFeatures],
) -> None:
    scan, proj, _ = scene
    assert scan.labels is not None
    labels = scan.labels.copy()
    labels[::7] = 255
    mask = label_mask(proj, labels)
    assert mask.dtype == np.uint8 and mask.shape == GRID.shape
    assert np.all(mask[proj.winner < 0] == 0)
    has = proj.winner >= 0
    np.testing.assert_array_equal(mask[has], labels[proj.winner[has]])
    assert set(np.unique(mask).tolist()) <= {0, 1, 2, 3, 255}


def test_density_map(scene: tuple[Scan, Projection, PointFeatures]) -> None:
    _, proj, _ = scene
    dens = density_map(proj.density)
    assert np.all(dens[proj.density == 0] == 0)
    assert dens[proj.density > 0].min() >= 0.01 - 1e-6 and dens.max() <= 1.0


@pytest.mark.slow
def test_all_stacks_of_a_full_grid_are_fast() -> None:
    """540 x 1440 grid, 1.15 M points: the maps stage alone (features given) well under 1 s."""
    scan = ray_cast_scene(step_deg=0.2)
    xyz = scan.scanner_xyz()
    proj = project(xyz, GridParams())
    feats = compute_features(xyz, FeatureParams())
    build_cube(scan, proj, feats)  # warm up imports
    cpu, wall = time.process_time(), time.perf_counter()
    cube = build_cube(scan, proj, feats)
    cpu, wall = time.process_time() - cpu, time.perf_counter() - wall
    assert cube.data.shape == (21, 540, 1440)
    print(f"maps stage, all stacks, 540 x 1440: {cpu:.3f} s CPU, {wall:.3f} s wall")
    assert cpu < 3.0, f"maps stage took {cpu:.2f} s CPU"  # CPU time: robust to a busy CI box
