"""Ensemble statistics: probabilities, pseudo-labels, confidence, entropies, mutual information.

The paper (supplement Stage 2, Eqs. ensemble_logits-uncertainty_epistemic) averages member *logits*,
takes the softmax as the ensemble distribution and defines epistemic uncertainty as
``H[softmax(mean z)] - mean_m H[p_m]``. That difference is not a mutual information and can be
negative (averaging logits sharpens the distribution). The default here is the BALD form
(``combine="mean_prob"``): the ensemble distribution is the mean of the member probabilities, so
``H[mean p] >= mean H[p_m]`` by concavity of entropy and the mutual information is >= 0. Its only
negative values are float32 rounding (~1e-7) where members agree; they are clipped at 0.
``combine="mean_logit"`` reproduces the paper exactly, negative values included (not clipped, so an
ablation sees them).

The pseudo-label is always the argmax of the ensemble distribution chosen by ``combine`` (mean
probability by default, softmax of the mean logit with ``"mean_logit"``); the argmax of the mean
logit and of its softmax are the same. All logarithms are natural (nats); the ``*_normalised``
properties divide by ``log K`` for display in [0, 1].

Void pixels (no laser return) are certain by definition: their ensemble distribution is one-hot on
the Void class, pseudo-label and every member prediction are Void, confidence is 1 and all
uncertainties are 0, so they never reach the review queue or the uncertainty metrics.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

Combine = Literal["mean_prob", "mean_logit"]

_TINY = np.finfo(np.float32).tiny


@dataclass(frozen=True)
class EnsembleStats:
    """Per-pixel ensemble outputs of one scan; H, W are the spherical grid, K classes, M members.

    probs: (K, H, W) float32 ensemble distribution (see ``combine``); one-hot Void where ``void``.
    pseudo_label: (H, W) uint8 argmax of ``probs``; ``void_class`` where ``void``.
    confidence: (H, W) float32 max of ``probs`` (1 where ``void``).
    entropy: (H, W) float32 predictive (total) entropy H[probs] in nats, in [0, log K].
    expected_entropy: (H, W) float32 mean over members of H[p_m] (aleatoric part), nats.
    mutual_info: (H, W) float32 entropy - expected_entropy (epistemic part), nats; >= 0 for
        ``mean_prob``, may be negative for ``mean_logit`` (the paper's definition).
    member_labels: (M, H, W) uint8 argmax of each member; ``void_class`` where ``void``.
    void: (H, W) bool, True where the pixel has no point.
    combine: how members were combined.
    """

    probs: np.ndarray
    pseudo_label: np.ndarray
    confidence: np.ndarray
    entropy: np.ndarray
    expected_entropy: np.ndarray
    mutual_info: np.ndarray
    member_labels: np.ndarray
    void: np.ndarray
    combine: Combine

    @property
    def num_classes(self) -> int:
        return int(self.probs.shape[0])

    @property
    def num_members(self) -> int:
        return int(self.member_labels.shape[0])

    def _normalise(self, values: np.ndarray) -> np.ndarray:
        if self.num_classes < 2:
            return np.zeros_like(values)
        return (values / np.float32(math.log(self.num_classes))).astype(np.float32)

    @property
    def entropy_normalised(self) -> np.ndarray:
        """(H, W) float32 entropy / log K, in [0, 1]."""
        return self._normalise(self.entropy)

    @property
    def expected_entropy_normalised(self) -> np.ndarray:
        """(H, W) float32 expected entropy / log K, in [0, 1]."""
        return self._normalise(self.expected_entropy)

    @property
    def mutual_info_normalised(self) -> np.ndarray:
        """(H, W) float32 mutual information / log K, in [0, 1] for ``mean_prob``."""
        return self._normalise(self.mutual_info)


def _entropy(probs: np.ndarray) -> np.ndarray:
    """Shannon entropy in nats over the class axis (-3); 0 log 0 = 0 (0 times log tiny).

    A loop over classes keeps temporaries to one class slice and is faster than a reduction
    along a strided axis.
    """
    out = np.zeros(probs.shape[:-3] + probs.shape[-2:], dtype=np.float32)
    for c in range(probs.shape[-3]):
        pc = probs[..., c, :, :]
        out -= pc * np.log(np.maximum(pc, _TINY))
    return out


def _argmax_max(probs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """uint8 argmax (first maximum on ties, as np.argmax) and max over the class axis (-3)."""
    best = probs[..., 0, :, :].copy()
    arg = np.zeros(best.shape, dtype=np.uint8)
    for c in range(1, probs.shape[-3]):
        pc = probs[..., c, :, :]
        higher = pc > best
        arg[higher] = c
        np.maximum(best, pc, out=best)
    return arg, best


def _softmax(logits: np.ndarray, axis: int) -> np.ndarray:
    shifted = logits - logits.max(axis=axis, keepdims=True)
    np.exp(shifted, out=shifted)
    shifted /= shifted.sum(axis=axis, keepdims=True)
    return shifted


def ensemble_stats(
    member_probs: np.ndarray,
    void: np.ndarray,
    *,
    combine: Combine = "mean_prob",
    member_logits: np.ndarray | None = None,
    void_class: int = 0,
) -> EnsembleStats:
    """Combine M members' softmax outputs of one scan into pseudo-labels and uncertainty maps.

    member_probs: (M, K, H, W) float32 softmax probabilities (each member's classes sum to 1; not
        re-normalised here).
    void: (H, W) bool, True where the pixel has no point (``Projection.winner == -1``).
    combine: ``"mean_prob"`` (BALD, default) or ``"mean_logit"`` (the paper; needs member_logits).
    member_logits: (M, K, H, W) float logits, used only by ``"mean_logit"``.
    void_class: the class id forced where ``void`` (the schema's Void, 0 by convention).
    """
    if member_probs.ndim != 4:
        raise ValueError(f"member_probs must be (M, K, H, W), got shape {member_probs.shape}")
    m, k, h, w = member_probs.shape
    if m < 1 or k < 1 or k > 256:
        raise ValueError(f"need M >= 1 members and 1 <= K <= 256 classes, got M={m}, K={k}")
    if void.shape != (h, w):
        raise ValueError(f"void has shape {void.shape}, expected {(h, w)}")
    if not 0 <= void_class < k:
        raise ValueError(f"void_class {void_class} is not one of the {k} classes")
    p = np.asarray(member_probs, dtype=np.float32)
    void = np.asarray(void, dtype=bool)

    if combine == "mean_prob":
        probs = p.mean(axis=0, dtype=np.float32)
    elif combine == "mean_logit":
        if member_logits is None or member_logits.shape != p.shape:
            got = None if member_logits is None else member_logits.shape
            raise ValueError(
                f"combine='mean_logit' needs member_logits of shape {p.shape}, got {got}"
            )
        probs = _softmax(np.asarray(member_logits, dtype=np.float32).mean(axis=0), axis=0)
    else:
        raise ValueError(f"unknown combine {combine!r}; use 'mean_prob' or 'mean_logit'")

    entropy = _entropy(probs)
    expected_entropy = _entropy(p).mean(axis=0, dtype=np.float32)
    mutual_info = entropy - expected_entropy
    if combine == "mean_prob":
        np.maximum(mutual_info, 0.0, out=mutual_info)  # float32 rounding only; >= 0 in exact maths

    pseudo_label, confidence = _argmax_max(probs)
    member_labels, _ = _argmax_max(p)

    probs[:, void] = 0.0
    probs[void_class, void] = 1.0
    pseudo_label[void] = void_class
    member_labels[:, void] = void_class
    confidence[void] = 1.0
    for u in (entropy, expected_entropy, mutual_info):
        u[void] = 0.0
    return EnsembleStats(
        probs=probs,
        pseudo_label=pseudo_label,
        confidence=confidence,
        entropy=entropy,
        expected_entropy=expected_entropy,
        mutual_info=mutual_info,
        member_labels=member_labels,
        void=void,
        combine=combine,
    )
