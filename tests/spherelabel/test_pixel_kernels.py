"""The numba map kernels against their numpy formulas (spherelabel.maps conventions)."""

from __future__ import annotations

import numpy as np

from spherelabel.pixel_kernels import affine3, normals_to_rgb, stretch_into


def test_stretch_into_clips_scales_and_floors_non_finite() -> None:
    rng = np.random.default_rng(0)
    x = rng.normal(size=1000).astype(np.float32)
    x[[3, 7, 11]] = [np.nan, np.inf, -np.inf]
    out = np.empty_like(x)
    bad = stretch_into(x, -1.0, 1.5, 0.01, out)
    assert bad == 3
    want = 0.01 + 0.99 * np.clip((x.astype(np.float64) + 1.0) / 2.5, 0.0, 1.0)
    ok = np.isfinite(x)
    np.testing.assert_allclose(out[ok], want[ok], atol=1e-6)
    assert np.all(out[~ok] == np.float32(0.01))
    assert out.min() >= np.float32(0.01) and out.max() <= 1.0


def _hsv_to_rgb(h: np.ndarray, s: float, v: np.ndarray) -> np.ndarray:
    out = np.empty((len(h), 3))
    for c, n in enumerate((5.0, 3.0, 1.0)):
        k = np.mod(np.mod(h, 1.0) * 6.0 + n, 6.0)
        out[:, c] = v - v * s * np.clip(np.minimum(k, 4.0 - k), 0.0, 1.0)
    return out


def test_normals_to_rgb_rotates_renormalises_and_colours() -> None:
    rng = np.random.default_rng(1)
    n = rng.normal(size=(500, 3))
    n[:5] = [[0, 0, 0], [np.nan, 0, 1], [0, 0, 1], [0, 0, -1], [1, 0, 0]]
    angle = 0.3
    rot = np.array(
        [[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]]
    )
    out = np.empty((500, 3), np.float32)
    normals_to_rgb((2.5 * n).astype(np.float32), rot, 0.6, 0.01, out)  # not unit: renormalised
    world = n @ rot.T
    with np.errstate(invalid="ignore"):
        world /= np.linalg.norm(world, axis=1, keepdims=True)
    hue = np.arctan2(world[:, 1], world[:, 0]) / (2 * np.pi)
    value = np.arcsin(np.clip(world[:, 2], -1, 1)) / np.pi + 0.5
    want = 0.01 + 0.99 * _hsv_to_rgb(hue, 0.6, value)
    np.testing.assert_allclose(out[2:], want[2:], atol=1e-5)
    assert np.all(out[:2] == np.float32(0.01))  # zero-length and NaN normals
    assert abs(float(out[2].max()) - 1.0) < 1e-6  # straight up: full value (HSV v = max)


def test_affine3_matches_matmul() -> None:
    rng = np.random.default_rng(2)
    x = rng.uniform(0.01, 1, (2000, 9)).astype(np.float32)
    m = rng.normal(size=(9, 3))
    shift = rng.normal(size=3)
    got = affine3(x, m, shift)
    assert got.dtype == np.float32 and got.shape == (2000, 3)
    np.testing.assert_allclose(got, x.astype(np.float64) @ m - shift, rtol=1e-5, atol=1e-5)
