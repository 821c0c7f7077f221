"""Stack registry (paper codes, concatenations, errors) and the statistical stacks PCA/MNF/ICA."""

from __future__ import annotations

import numpy as np
import pytest

from spherelabel.components import fit_ica, fit_mnf, fit_pca, neighbour_differences
from spherelabel.errors import ConfigError
from spherelabel.stacks import ALL_STACKS, GROUPS, needed_groups, resolve, resolve_all


@pytest.mark.parametrize("code", list(GROUPS))
def test_every_base_code_resolves_to_three_channels(code: str) -> None:
    stack = resolve(code)
    assert stack.name == code and stack.groups == (code,)
    assert stack.channels == list(GROUPS[code])


@pytest.mark.parametrize("name", ALL_STACKS)
def test_all_paper_stacks_resolve_in_groups_of_three(name: str) -> None:
    stack = resolve(name)
    assert stack.name == name
    assert len(stack.channels) == 3 * len(stack.groups)


def test_concatenations_keep_order_and_spelling_variants() -> None:
    assert resolve("IRZ_N3_CAP_PCA").groups == ("IRZ", "N3", "CAP", "PCA")
    assert resolve("irz_n3_cap").name == "IRZ_N3_CAP"
    assert resolve("I.R.Z_C.A.P").name == "IRZ_CAP"
    assert resolve("IRZ_raw_N3").groups == ("IRZ_raw", "N3")
    assert resolve("irz_RAW").name == "IRZ_raw"
    assert resolve("N3_IRZ").channels[:3] == ["n3_r", "n3_g", "n3_b"]


@pytest.mark.parametrize("bad", ["XYZ", "IRZ_FOO", "", "IRZ__N3", "raw", "IRZ_IRZ"])
def test_unknown_or_repeated_code_is_a_config_error_listing_valid_codes(bad: str) -> None:
    with pytest.raises(ConfigError) as err:
        resolve(bad)
    if bad != "IRZ_IRZ":
        for code in GROUPS:
            assert code in str(err.value)


def test_resolve_all_drops_repeats_and_needed_groups_is_registry_ordered() -> None:
    stacks = resolve_all(["PCA", "IRZ_N3", "irz_n3", "CAP"])
    assert [s.name for s in stacks] == ["PCA", "IRZ_N3", "CAP"]
    assert needed_groups(stacks) == ["IRZ", "N3", "CAP", "PCA"]
    with pytest.raises(ConfigError):
        resolve_all([])


def _mixed(n: int = 20_000, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Three independent non-Gaussian sources mixed into 9 channels plus small noise."""
    rng = np.random.default_rng(seed)
    sources = np.stack(
        [rng.uniform(-1, 1, n), rng.laplace(0, 1, n), np.sign(rng.normal(size=n))], axis=1
    )
    mixing = rng.normal(size=(3, 9))
    x = sources @ mixing + 0.01 * rng.normal(size=(n, 9))
    return x.astype(np.float32), sources


def test_pca_components_are_decorrelated_and_ranked() -> None:
    x, _ = _mixed()
    fit = fit_pca(x)
    scores = fit.apply(x)
    assert scores.shape == (len(x), 3) and scores.dtype == np.float32
    cov = np.cov(scores.astype(np.float64), rowvar=False)
    off = cov - np.diag(np.diag(cov))
    assert np.abs(off).max() < 1e-3 * cov.max()
    assert np.all(np.diff(np.diag(cov)) <= 0)
    ratio = fit.info["explained_variance_ratio"]
    assert sum(ratio) > 0.99  # three sources explain nearly everything


def test_pca_is_deterministic_with_fixed_signs() -> None:
    x, _ = _mixed()
    a, b = fit_pca(x), fit_pca(-x + 5)
    pivot_a = a.matrix[np.argmax(np.abs(a.matrix), axis=0), range(3)]
    assert np.all(pivot_a > 0)
    np.testing.assert_allclose(np.abs(a.matrix), np.abs(b.matrix), atol=1e-6)


def test_ica_recovers_independent_sources() -> None:
    x, sources = _mixed()
    fit = fit_ica(x, seed=0, max_iter=400, tol=1e-4)
    scores = fit.apply(x)
    assert scores.shape == (len(x), 3) and np.isfinite(scores).all()
    corr = np.abs(np.corrcoef(scores.T, sources.T)[:3, 3:])
    assert np.all(corr.max(axis=1) > 0.95)
    again = fit_ica(x, seed=0, max_iter=400, tol=1e-4)
    np.testing.assert_array_equal(fit.matrix, again.matrix)


def _image_with_noise(h: int, w: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A smooth 3-channel image where channel 2 is pure pixel noise: (H*W, 3) values, flat idx."""
    rng = np.random.default_rng(seed)
    rows, cols = np.mgrid[0:h, 0:w]
    smooth1 = np.sin(rows / 7.0) + np.cos(2 * np.pi * cols / w)
    smooth2 = rows / h
    noise = rng.normal(scale=0.5, size=(h, w))
    img = np.stack([smooth1 + 0.05 * rng.normal(size=(h, w)), smooth2, noise], axis=-1)
    return img.reshape(-1, 3).astype(np.float32), np.arange(h * w)


def test_mnf_ranks_smooth_signal_above_pixel_noise() -> None:
    h, w = 60, 120
    values, idx = _image_with_noise(h, w)
    sample = np.arange(len(values))
    diffs = neighbour_differences(values, idx, (h, w), sample)
    fit = fit_mnf(values, diffs)
    scores = fit.apply(values)
    assert scores.shape == (h * w, 3) and np.isfinite(scores).all()
    snr = fit.info["noise_fraction_eigenvalues"]
    assert snr[0] >= snr[1] >= snr[2]
    # the noise channel (2) carries almost no weight in the top component
    first = fit.matrix[:, 0] / np.linalg.norm(fit.matrix[:, 0])
    assert abs(first[2]) < 0.05


def test_mnf_stays_finite_with_a_constant_channel() -> None:
    values, idx = _image_with_noise(20, 40)
    values[:, 1] = 0.01  # a constant channel has no noise at all
    diffs = neighbour_differences(values, idx, (20, 40), np.arange(len(values)))
    scores = fit_mnf(values, diffs).apply(values)
    assert np.isfinite(scores).all()


def test_neighbour_differences_wrap_in_azimuth_and_skip_void() -> None:
    h, w = 2, 4
    values = np.arange(h * w, dtype=np.float32).reshape(-1, 1)
    valid_idx = np.array([0, 3, 4, 5, 6, 7])  # pixels 1 and 2 are void
    vals = values[valid_idx]
    diffs = neighbour_differences(vals, valid_idx, (h, w), np.arange(len(valid_idx)))
    got = sorted(diffs[:, 0].tolist())
    # right pairs (wrap 3->0, 4->5, 5->6, 6->7, 7->4), below pairs (0->4, 3->7)
    expected = sorted([3 - 0, 4 - 5, 5 - 6, 6 - 7, 7 - 4, 0 - 4, 3 - 7])
    assert got == expected
