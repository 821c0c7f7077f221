"""Registered plots to pseudo scans: scanner voids found, points split and re-centred."""

from __future__ import annotations

import numpy as np
import pytest

from spherelabel.errors import ConfigError
from spherelabel.pseudo_scans import (
    VoidParams,
    detect_scanner_centres,
    ground_points,
    pseudo_scans,
)
from spherelabel.scan import Scan
from spherelabel.synthetic import SynthParams, generate_plot

STATIONS = np.array([[0.0, 0.0], [12.0, -6.0], [-8.0, 10.0]])
ORIGIN = np.array([350_000.0, 6_780_000.0, 120.0])  # a georeferenced plot


@pytest.fixture(scope="module")
def plot() -> Scan:
    """Three tripod scans (blind cone below) of one boreal plot, merged as a registered plot."""
    params = SynthParams(step_v_deg=0.75, step_h_deg=0.75, inverted=True, offset=tuple(ORIGIN))
    scans = generate_plot("forest", 2, STATIONS, params)
    world = np.concatenate([s.world_xyz() for s in scans])
    return Scan(
        xyz=world - ORIGIN,
        offset=ORIGIN,
        labels=np.concatenate([s.labels for s in scans]),
        intensity=np.concatenate([s.intensity for s in scans]),
        name="plot",
        schema="forestsemantic",
    )


def _errors(found: np.ndarray, truth: np.ndarray) -> np.ndarray:
    return np.array([np.min(np.hypot(*(found - t).T)) for t in truth])


def test_detects_the_three_scanner_voids(plot: Scan) -> None:
    found = detect_scanner_centres(plot.world_xyz())
    assert found.shape == (3, 2)
    assert _errors(found, STATIONS + ORIGIN[:2]).max() < 0.3


@pytest.mark.parametrize("fraction", [0.2, 0.05])
def test_detection_survives_random_subsampling(plot: Scan, fraction: float) -> None:
    keep = np.random.default_rng(1).random(len(plot)) < fraction
    found = detect_scanner_centres(plot.world_xyz()[keep])
    assert len(found) == 3
    assert _errors(found, STATIONS + ORIGIN[:2]).max() < 0.3


def test_ground_points_ignore_the_canopy_above_a_void(plot: Scan) -> None:
    is_ground = ground_points(plot.world_xyz(), VoidParams())
    assert plot.labels is not None
    assert np.mean(plot.labels[is_ground] == 1) > 0.9
    assert np.mean(is_ground[plot.labels == 1]) > 0.95


def test_pseudo_scans_split_by_nearest_centre_and_recentre(plot: Scan) -> None:
    parts = pseudo_scans(plot, keep_fraction=0.05, seed=3)
    assert len(parts) == 3
    assert sum(len(p) for p in parts) == round(0.05 * len(plot))
    mean_z = np.concatenate([p.world_xyz()[:, 2] for p in parts]).mean()
    centres = np.array([p.offset[:2] for p in parts])
    for k, part in enumerate(parts):
        np.testing.assert_allclose(part.offset[2], mean_z, atol=1e-6)
        np.testing.assert_allclose(part.pose[:3, 3], part.offset)
        assert part.pose_provenance == "given"
        np.testing.assert_allclose(part.scanner_xyz(), part.xyz, atol=1e-6)
        xy = part.world_xyz()[:, :2]
        d = np.hypot(xy[:, None, 0] - centres[None, :, 0], xy[:, None, 1] - centres[None, :, 1])
        assert np.all(np.argmin(d, axis=1) == k)
        assert part.labels is not None and part.schema == "forestsemantic"
        assert part.name == f"plot/pseudo{k}"


def test_given_centres_and_height_are_used_as_is(plot: Scan) -> None:
    centres = STATIONS[:2] + ORIGIN[:2]
    parts = pseudo_scans(plot, centres, centre_z=ORIGIN[2])
    assert len(parts) == 2 and sum(len(p) for p in parts) == len(plot)
    np.testing.assert_allclose(parts[1].offset, [*centres[1], ORIGIN[2]])
    world = np.concatenate([p.world_xyz() for p in parts])
    np.testing.assert_allclose(np.sort(world[:, 2]), np.sort(plot.world_xyz()[:, 2]), atol=1e-3)


def test_a_plot_without_voids_is_an_error() -> None:
    rng = np.random.default_rng(0)
    flat = np.column_stack([rng.uniform(0, 20, (200_000, 2)), rng.normal(0, 0.01, 200_000)])
    assert detect_scanner_centres(flat).shape == (0, 2)
    with pytest.raises(ConfigError, match="no scanner void"):
        pseudo_scans(Scan(xyz=flat))
    with pytest.raises(ConfigError, match="keep_fraction"):
        pseudo_scans(Scan(xyz=flat), keep_fraction=1.5)
