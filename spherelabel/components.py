"""Statistical stacks: PCA, MNF and ICA of the nine-channel set IRZ + N3 + CAP.

Each is a linear map fitted on a random subsample of valid pixels (fast and deterministic for a
fixed seed) and applied to every valid pixel: ``scores = (x - mean) @ matrix``. Component signs are
fixed so that each component's largest-magnitude coefficient is positive (svd_flip convention), so
the same scan always gives the same colours.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .pixel_kernels import affine3

N_COMPONENTS = 3


@dataclass
class LinearTransform:
    """``scores = (x - mean) @ matrix``; mean (C,) float64, matrix (C, 3) float64."""

    mean: np.ndarray
    matrix: np.ndarray
    info: dict[str, Any] = field(default_factory=dict)

    def apply(self, x: np.ndarray) -> np.ndarray:
        """(N, C) float32 pixel values -> (N, 3) float32 component scores."""
        shift = self.mean @ self.matrix  # (x - m) M = x M - m M, no copy of x
        return affine3(np.asarray(x, dtype=np.float32), self.matrix, shift)


def _orient(matrix: np.ndarray) -> np.ndarray:
    """Flip each column so its largest-magnitude coefficient is positive."""
    pivot = matrix[np.argmax(np.abs(matrix), axis=0), np.arange(matrix.shape[1])]
    return matrix * np.where(pivot < 0, -1.0, 1.0)


def _top_eigen(cov: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """The ``k`` largest eigenvalues (descending) and their eigenvectors (columns) of ``cov``."""
    vals, vecs = np.linalg.eigh(cov)
    order = np.argsort(vals)[::-1][:k]
    return vals[order], vecs[:, order]


def fit_pca(sample: np.ndarray) -> LinearTransform:
    """PCA of (M, C) pixel values (centred, not scaled: every channel is already in [0.01, 1])."""
    x = sample.astype(np.float64)
    mean = x.mean(axis=0)
    cov = np.cov(x, rowvar=False)
    vals, vecs = _top_eigen(cov, N_COMPONENTS)
    total = float(np.trace(cov))
    ratio = (vals / total).tolist() if total > 0 else [0.0] * N_COMPONENTS
    return LinearTransform(mean, _orient(vecs), {"explained_variance_ratio": ratio})


def neighbour_differences(
    values: np.ndarray, valid_idx: np.ndarray, shape: tuple[int, int], sample: np.ndarray
) -> np.ndarray:
    """Differences between sampled valid pixels and their right and lower neighbours.

    Args:
        values: (Nv, C) float32 values of the valid pixels.
        valid_idx: (Nv,) int64 flat pixel index (row * W + col) of each row of ``values``.
        shape: (H, W) of the grid.
        sample: (S,) int64 rows of ``values`` to take differences at.

    Returns (D, C) float64, one row per pair whose neighbour is valid. The right neighbour wraps
    around in azimuth (column W-1 neighbours column 0); the lower one does not wrap.
    """
    h, w = shape
    where = np.full(h * w, -1, dtype=np.int64)
    where[valid_idx] = np.arange(len(valid_idx))
    flat = valid_idx[sample]
    row, col = np.divmod(flat, w)
    right = where[row * w + (col + 1) % w]
    below = np.where(row + 1 < h, where[np.minimum(row + 1, h - 1) * w + col], -1)
    diffs = []
    for other in (right, below):
        ok = other >= 0
        diffs.append(values[sample[ok]].astype(np.float64) - values[other[ok]])
    return np.concatenate(diffs, axis=0)


def fit_mnf(sample: np.ndarray, diffs: np.ndarray, *, ridge: float = 1e-6) -> LinearTransform:
    """Minimum Noise Fraction (Green et al. 1988): noise-whiten, then PCA; ranked by SNR.

    The noise covariance is half the covariance of neighbour differences (neighbouring pixels share
    the signal, their noise is independent). ``ridge`` (relative to the mean noise variance) keeps
    whitening finite for a channel without noise, e.g. a constant intensity map.
    """
    x = sample.astype(np.float64)
    mean = x.mean(axis=0)
    c = x.shape[1]
    noise = np.eye(c) if len(diffs) < 2 else diffs.T @ diffs / (2.0 * len(diffs))
    floor = ridge * max(float(np.trace(noise)) / c, 1e-12)
    nvals, nvecs = np.linalg.eigh(noise + floor * np.eye(c))
    whiten = nvecs / np.sqrt(nvals)
    signal = whiten.T @ np.cov(x, rowvar=False) @ whiten
    snr, vecs = _top_eigen(signal, N_COMPONENTS)
    return LinearTransform(
        mean, _orient(whiten @ vecs), {"noise_fraction_eigenvalues": snr.tolist()}
    )


def fit_ica(sample: np.ndarray, *, seed: int, max_iter: int, tol: float) -> LinearTransform:
    """FastICA (Hyvärinen 1999; parallel, logcosh, as scikit-learn's) with three unit-variance
    components of (M, C) pixel values; ``seed`` fixes the starting rotation.

    The data are centred and whitened onto their three leading principal directions, then a
    rotation ``W`` is iterated to the fixed point of ``W <- E[g(WZ) Z] - E[g'(WZ)] W`` with
    ``g = tanh``, decorrelated symmetrically after every step, until no row turns by more than
    ``tol``. Written here rather than imported: scikit-learn's import costs a second of the
    whole ``spherelabel project`` on its own.
    """
    x = sample.astype(np.float64)
    mean = x.mean(axis=0)
    vals, vecs = _top_eigen(np.cov(x, rowvar=False), N_COMPONENTS)
    whiten = vecs / np.sqrt(np.maximum(vals, 1e-12))  # (C, 3): unit variance along each
    z = (x - mean) @ whiten  # (M, 3)
    w = _decorrelate(np.random.default_rng(seed).standard_normal((N_COMPONENTS, N_COMPONENTS)))
    converged, n_iter = False, max_iter
    for i in range(1, max_iter + 1):
        g = np.tanh(z @ w.T)  # (M, 3)
        new = _decorrelate(g.T @ z / len(z) - (1.0 - g**2).mean(axis=0)[:, None] * w)
        turn = float(np.max(np.abs(np.abs(np.einsum("ij,ij->i", new, w)) - 1.0)))
        w = new
        if turn < tol:
            converged, n_iter = True, i
            break
    matrix = _orient(whiten @ w.T)
    return LinearTransform(mean, matrix, {"converged": converged, "n_iter": n_iter})


def _decorrelate(w: np.ndarray) -> np.ndarray:
    """(W Wᵀ)^(-1/2) W: the orthogonal matrix nearest to ``w`` (symmetric decorrelation)."""
    s, u = np.linalg.eigh(w @ w.T)
    return (u / np.sqrt(np.maximum(s, 1e-12))) @ u.T @ w
