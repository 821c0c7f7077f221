"""Normals and eigen-descriptors: analytic shapes, exactness against brute force, tiling, flags."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError
from scipy.spatial import cKDTree

from spherelabel.eigen import eigen_batch
from spherelabel.features import DESCRIPTORS, FeatureParams, PointFeatures, compute_features
from spherelabel.search import nearest_within
from spherelabel.tiles import plan_tiles


def brute_force(
    xyz: np.ndarray, queries: np.ndarray, params: FeatureParams
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eigenvalues, smallest eigenvectors and counts of the exact capped neighbourhoods.

    Every point within the radius, sorted by (float64 squared distance, index), the first
    ``max_neighbors`` kept; numpy covariance (ddof=1) and eigh.
    """
    tree = cKDTree(xyz)
    reach = params.r_max if params.adaptive else params.radius
    vals = np.full((len(queries), 3), np.nan)
    vecs = np.full((len(queries), 3), np.nan)
    counts = np.zeros(len(queries), dtype=int)
    for row, q in enumerate(queries):
        cand = np.asarray(tree.query_ball_point(xyz[q], reach * 1.001), dtype=np.int64)
        d2 = ((xyz[cand].astype(np.float64) - xyz[q].astype(np.float64)) ** 2).sum(axis=1)
        order = np.lexsort((cand, d2))
        cand, d2 = cand[order], d2[order]
        cand, d2 = cand[d2 <= reach**2], d2[d2 <= reach**2]
        if params.adaptive:
            dk = np.sqrt(d2[params.k]) if len(d2) > params.k else np.inf
            r_i = min(max(params.scale * dk, params.r_min), params.r_max)
            cand = cand[d2 <= r_i**2]
        cand = cand[: params.max_neighbors]
        counts[row] = len(cand)
        if len(cand) >= params.min_neighbors:
            w, v = np.linalg.eigh(np.cov(xyz[cand].astype(np.float64).T, ddof=1))
            vals[row], vecs[row] = w, v[:, 0]
    return vals, vecs, counts


def scene(n: int = 20000, seed: int = 0) -> np.ndarray:
    """Points all around a scanner at the origin: ground, wall, trunk, blob and sparse dust."""
    rng = np.random.default_rng(seed)
    k = n // 5
    ground = np.c_[rng.uniform(-4, 4, (k, 2)), np.full(k, -1.5)]
    wall = np.c_[rng.uniform(-3, 3, k), np.full(k, 3.0), rng.uniform(-1.5, 1.5, k)]
    t = rng.uniform(0, 2 * np.pi, k)
    trunk = np.c_[-2 + 0.1 * np.cos(t), -1 + 0.1 * np.sin(t), rng.uniform(-1.5, 2, k)]
    blob = rng.normal([1.5, -2.0, 0.5], 0.08, (k, 3))
    dust = rng.uniform(-5, 5, (n - 4 * k, 3))
    return np.concatenate([ground, wall, trunk, blob, dust]).astype(np.float32)


def test_plane_line_and_blob_have_their_shapes() -> None:
    rng = np.random.default_rng(1)
    lattice = np.stack(np.meshgrid(np.arange(-31.5, 32), np.arange(-31.5, 32)), -1).reshape(-1, 2)
    plane = np.c_[lattice[:4000] * 0.01 + rng.normal(0, 1e-4, (4000, 2)), np.full(4000, -1.5)]
    line = np.c_[rng.uniform(-1, 1, 2000), np.full(2000, 2.0), np.full(2000, 0.3)]
    blob = rng.uniform(-0.05, 0.05, (4000, 3)) + [3.0, 0.0, 0.0]
    xyz = np.concatenate([plane, line, blob]).astype(np.float32)
    f = compute_features(xyz, FeatureParams(radius=0.06, max_neighbors=50))
    centre = np.abs(xyz[:4000, :2] - xyz[:4000, :2].mean(0)).max(axis=1) < 0.2  # off the border
    assert centre.sum() > 1000
    assert np.median(f.descriptor("planarity")[:4000][centre]) > 0.85
    assert np.median(f.descriptor("verticality")[:4000][centre]) < 0.01
    # plane below the scanner: normals point up, toward the scanner at the origin
    assert (f.normals[:4000][centre, 2] > 0.99).all()
    assert np.median(f.descriptor("linearity")[4000:6000]) > 0.95
    core = np.abs(xyz[6000:] - [3.0, 0.0, 0.0]).max(axis=1) < 0.02
    assert np.median(f.descriptor("sphericity")[6000:][core]) > 0.5
    assert np.median(f.descriptor("omnivariance")[6000:][core]) > np.median(
        f.descriptor("omnivariance")[:4000][centre]
    )
    assert f.valid.all()


def test_normals_face_the_scanner() -> None:
    xyz = scene()
    f = compute_features(xyz)
    ok = f.valid
    facing = np.einsum("ij,ij->i", f.normals[ok], -xyz[ok].astype(np.float64))
    assert (facing >= 0).all()
    np.testing.assert_allclose(np.linalg.norm(f.normals[ok], axis=1), 1.0, atol=1e-5)


@pytest.mark.parametrize(
    "params",
    [
        FeatureParams(),
        FeatureParams(radius=0.3, max_neighbors=20),  # the cap binds almost everywhere
        FeatureParams(adaptive=True),
    ],
    ids=["paper", "tight-cap", "adaptive"],
)
def test_capped_neighbourhoods_are_the_nearest(params: FeatureParams) -> None:
    xyz = scene()
    f = compute_features(xyz, params)
    queries = np.random.default_rng(2).choice(len(xyz), 400, replace=False)
    vals, vecs, counts = brute_force(xyz, queries, params)
    np.testing.assert_array_equal(f.neighbor_count[queries], counts)
    ok = np.isfinite(vals[:, 2])
    np.testing.assert_array_equal(f.valid[queries], ok)
    scale = vals[ok, 2:3]
    np.testing.assert_allclose(f.eigenvalues[queries][ok] / scale, vals[ok] / scale, atol=1e-5)
    planar = (vals[ok, 1] - vals[ok, 0]) > 1e-3 * vals[ok, 2]  # normal well defined
    dots = np.abs(np.einsum("ij,ij->i", f.normals[queries][ok], vecs[ok]))
    assert (dots[planar] > 0.999).all()
    if params.adaptive:
        assert ((f.radius >= params.r_min) & (f.radius <= params.r_max)).all()


def test_near_field_does_not_explode_and_stays_exact() -> None:
    # next to the scanner a 6 cm ball holds thousands of points: the cap must come from the
    # nearest ones without listing the whole ball (this test takes minutes if it does)
    rng = np.random.default_rng(7)
    patch = np.c_[rng.uniform(0.3, 0.4, (60000, 2)), rng.normal(-1.5, 0.0005, 60000)]
    xyz = patch.astype(np.float32)
    f = compute_features(xyz)
    queries = rng.choice(len(xyz), 50, replace=False)
    vals, _, counts = brute_force(xyz, queries, FeatureParams())
    assert counts.min() == 50
    np.testing.assert_array_equal(f.neighbor_count[queries], counts)
    np.testing.assert_allclose(f.eigenvalues[queries] / vals[:, 2:], vals / vals[:, 2:], atol=1e-5)


def test_nearest_within_matches_brute_force_with_ties() -> None:
    rng = np.random.default_rng(3)
    grid = np.stack(np.meshgrid(*[np.arange(12) * 0.01] * 3, indexing="ij"), -1).reshape(-1, 3)
    xyz = np.concatenate([grid, grid[:50], rng.uniform(0, 0.12, (500, 3))]).astype(np.float32)
    idx, dist = nearest_within(xyz, 10, 0.025)
    tree = cKDTree(xyz)
    for q in rng.choice(len(xyz), 200, replace=False):
        cand = np.asarray(tree.query_ball_point(xyz[q], 0.03), dtype=np.int64)
        d2 = ((xyz[cand].astype(np.float64) - xyz[q].astype(np.float64)) ** 2).sum(axis=1)
        cand = cand[np.lexsort((cand, d2))]
        d2 = np.sort(d2)
        want = cand[d2 <= 0.025**2][:10]
        got = idx[q][idx[q] >= 0]
        np.testing.assert_array_equal(got, want)
        np.testing.assert_allclose(dist[q][: len(got)], np.sqrt(d2[: len(got)]), rtol=1e-6)


def test_too_few_neighbours_give_nan_and_a_flag() -> None:
    rng = np.random.default_rng(4)
    dense = rng.normal([0, 2, 0], 0.01, (200, 3))
    lonely = np.array([[5, 5, 5], [5, 5, 5.03], [-5, 5, 5]])  # two and one within 6 cm
    same = np.repeat([[1.0, 1.0, 1.0]], 5, axis=0)  # degenerate: every point at one spot
    xyz = np.concatenate([dense, lonely, same, [[np.nan, 0, 0]]]).astype(np.float32)
    f = compute_features(xyz)
    assert f.valid[:200].all()
    assert not f.valid[200:].any()
    assert f.neighbor_count[200:203].tolist() == [2, 2, 1]
    for values in [f.eigenvalues[200:], f.normals[200:], *f.descriptors().values()]:
        assert np.isnan(
            values[200:] if values.ndim == 1 and len(values) == len(xyz) else values
        ).all()


def test_tiled_equals_untiled() -> None:
    xyz = scene(24000, seed=5)
    params = FeatureParams(radius=0.1, max_neighbors=30)
    tiles = plan_tiles(xyz, max_points=4000, margin=params.search_radius)
    assert len(tiles) >= 6
    assert sum(len(t.core) for t in tiles) == len(xyz)
    assert all(len(t.halo) > 0 for t in tiles)
    fractions: list[float] = []
    whole = compute_features(xyz, params)
    tiled = compute_features(
        xyz,
        params.model_copy(update={"tile_points": 4000}),
        progress=lambda f, _: fractions.append(f),
    )
    np.testing.assert_array_equal(tiled.neighbor_count, whole.neighbor_count)
    np.testing.assert_array_equal(tiled.valid, whole.valid)
    np.testing.assert_allclose(tiled.eigenvalues, whole.eigenvalues, rtol=1e-5, atol=1e-12)
    ok = whole.valid & (whole.eigenvalues[:, 1] > 1.01 * whole.eigenvalues[:, 0])
    dots = np.abs(np.einsum("ij,ij->i", tiled.normals[ok], whole.normals[ok]))
    assert (dots > 0.9999).all()
    assert fractions[-1] == 1.0 and fractions == sorted(fractions)


def test_descriptors_follow_their_formulas() -> None:
    eig = np.array([[0.1, 0.2, 0.7], [0.0, 0.0, 1.0], [1.0, 1.0, 1.0]], dtype=np.float32)
    normals = np.array([[0, 0, 1], [1, 0, 0], [0.6, 0, 0.8]], dtype=np.float32)
    f = PointFeatures(normals, eig, np.full(3, 10, np.int32), np.ones(3, bool), np.zeros(3))
    l1, l2, l3 = eig.T.astype(np.float64)
    expected = {
        "linearity": (l3 - l2) / l3,
        "planarity": (l2 - l1) / l3,
        "sphericity": l1 / l3,
        "anisotropy": (l3 - l1) / l3,
        "omnivariance": np.cbrt(l1 * l2 * l3),
        "curvature": l1 / (l1 + l2 + l3),
        "verticality": 1 - np.abs(normals[:, 2]),
    }
    assert set(expected) == set(DESCRIPTORS) == set(f.descriptors())
    for name, want in expected.items():
        np.testing.assert_allclose(f.descriptor(name), want, rtol=1e-6)
    # the paper's C.A.P: κ = λ1/Σλ, A = (λ3−λ2)/λ3 (its "anisotropy" is linearity), P = (λ2−λ1)/λ3
    cap = f.cap()
    np.testing.assert_allclose(cap[:, 0], l1 / (l1 + l2 + l3), rtol=1e-6)
    np.testing.assert_allclose(cap[:, 1], (l3 - l2) / l3, rtol=1e-6)
    np.testing.assert_allclose(cap[:, 2], (l2 - l1) / l3, rtol=1e-6)
    np.testing.assert_array_equal(f.descriptor("change_of_curvature"), f.descriptor("curvature"))
    with pytest.raises(KeyError):
        f.descriptor("roughness")


def test_closed_form_eigen_matches_numpy() -> None:
    rng = np.random.default_rng(6)
    a = rng.normal(size=(500, 3, 3))
    spd = a @ a.transpose(0, 2, 1)
    u = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    special = [
        u @ np.diag(d) @ u.T for d in ([0, 1, 1], [0, 0, 1], [1, 1, 1], [1e-9, 1, 2], [0, 0, 0])
    ]
    cov = np.concatenate([spd, special])
    vals, vecs = eigen_batch(cov)
    want, want_vecs = np.linalg.eigh(cov)
    np.testing.assert_allclose(vals, want, atol=1e-12 * np.abs(want).max())
    np.testing.assert_allclose(np.linalg.norm(vecs, axis=1), 1.0, atol=1e-12)
    # A v = λ1 v for the returned vector, repeated eigenvalues included
    residual = np.einsum("nij,nj->ni", cov, vecs) - vals[:, :1] * vecs
    assert np.abs(residual).max() < 1e-9 * max(1.0, np.abs(want).max())
    gap = (want[:, 1] - want[:, 0]) > 1e-6
    assert (np.abs(np.einsum("ij,ij->i", vecs[gap], want_vecs[gap][:, :, 0])) > 1 - 1e-9).all()


def test_bad_parameters_are_rejected() -> None:
    with pytest.raises(ValidationError):
        FeatureParams(radius=-1)
    with pytest.raises(ValidationError):
        FeatureParams(r_min=0.5, r_max=0.1)
    empty = compute_features(np.empty((0, 3), np.float32))
    assert len(empty) == 0
