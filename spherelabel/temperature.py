"""Temperature scaling (Guo et al. 2017): one scalar per member that calibrates its confidence.

Networks trained on few labels are over-confident: their softmax says 0.99 where they are right
80 % of the time, which misleads both the pseudo-label threshold of self-training and the
curators. Dividing the logits by a temperature ``T`` fitted on held-out labelled pixels (the
validation split) by minimising the negative log-likelihood fixes most of it without changing any
label (the argmax is invariant to ``T``). ``ece_before_after`` reports the expected calibration
error at ``T = 1`` and at the fitted ``T``.
"""

from __future__ import annotations

import math

import numpy as np

from .metrics import calibration

_LO, _HI = math.log(0.05), math.log(20.0)


def _nll(logits: np.ndarray, labels: np.ndarray, t: float) -> float:
    z = logits / t
    z = z - z.max(axis=1, keepdims=True)
    logsum = np.log(np.exp(z).sum(axis=1))
    return float((logsum - z[np.arange(len(labels)), labels]).mean())


def fit_temperature(
    logits: np.ndarray, labels: np.ndarray, *, max_pixels: int = 200_000, seed: int = 0
) -> float:
    """The temperature in [0.05, 20] that minimises the mean NLL of ``labels`` under
    ``softmax(logits / T)``; 1.0 when there is nothing to fit.

    logits: (N, K) float, masked classes (e.g. Void) at a large negative value; labels: (N,)
    int class ids. At most ``max_pixels`` pixels are used (a seeded random subset).
    """
    if logits.ndim != 2 or labels.shape != (logits.shape[0],):
        raise ValueError(f"logits {logits.shape} and labels {labels.shape} do not match")
    if len(labels) == 0:
        return 1.0
    x = np.asarray(logits, dtype=np.float64)
    y = np.asarray(labels, dtype=np.int64)
    if len(y) > max_pixels:
        keep = np.random.default_rng(seed).choice(len(y), max_pixels, replace=False)
        x, y = x[keep], y[keep]
    # golden-section search on log T (the NLL is unimodal in T)
    g = (math.sqrt(5.0) - 1.0) / 2.0
    a, b = _LO, _HI
    c, d = b - g * (b - a), a + g * (b - a)
    fc, fd = _nll(x, y, math.exp(c)), _nll(x, y, math.exp(d))
    for _ in range(40):
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - g * (b - a)
            fc = _nll(x, y, math.exp(c))
        else:
            a, c, fc = c, d, fd
            d = a + g * (b - a)
            fd = _nll(x, y, math.exp(d))
    return float(math.exp((a + b) / 2.0))


def softmax(logits: np.ndarray, temperature: float = 1.0, axis: int = 1) -> np.ndarray:
    z = np.asarray(logits, dtype=np.float64) / temperature
    z = z - z.max(axis=axis, keepdims=True)
    e = np.exp(z)
    return e / e.sum(axis=axis, keepdims=True)


def ece_before_after(
    logits: np.ndarray, labels: np.ndarray, temperature: float, *, bins: int = 15
) -> tuple[float, float]:
    """ECE of the max softmax probability at T = 1 and at ``temperature`` ((N, K), (N,))."""
    out = []
    for t in (1.0, temperature):
        p = softmax(logits, t)
        conf = p.max(axis=1)
        correct = p.argmax(axis=1) == labels
        out.append(calibration(conf, correct, bins=bins).ece)
    return out[0], out[1]
