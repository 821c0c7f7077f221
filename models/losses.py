"""The training loss: 0.5 Dice + 0.5 cross-entropy (paper, Eqs. S2), with per-pixel weights, or
Lovász-softmax + cross-entropy (Berman et al. 2018: a convex surrogate of each class's IoU, so a
thin class counts as much as ground however few pixels it has).

A pixel's weight is 1 for a human-verified label, a smaller value for a confident pseudo-label and 0
for everything the loss must not see: label 255 (not labelled), Void (no return; known from the
density map), tile buffers and padding. Weight-0 pixels get exactly zero gradient.

The Void class never competes: its logit is masked out before the softmax, because a pixel with a
return is never Void and a pixel without one is Void by definition (``void_logits``).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from spherelabel.scan import UNLABELLED

_MASKED = -1.0e9  # finite, so a weight-0 pixel whose target is the masked class stays NaN-free


def void_logits(logits: torch.Tensor, void_id: int) -> torch.Tensor:
    """(B, K, h, w) logits with class ``void_id`` set to a large negative value (float32)."""
    out = logits.float().clone()
    out[:, void_id] = _MASKED
    return out


def pixel_weights(
    labels: torch.Tensor,
    void: torch.Tensor,
    *,
    void_id: int,
    verified: torch.Tensor | None = None,
    confidence: torch.Tensor | None = None,
    threshold: float = 0.9,
    pseudo_weight: float = 0.3,
) -> torch.Tensor:
    """Per-pixel loss weights (same shape as ``labels``, float32).

    Args:
        labels: (…, H, W) uint8/int64 class ids; 255 = not labelled.
        void: (…, H, W) bool, True where the pixel has no return.
        void_id: the schema's Void class id; a pixel labelled Void is not learnt from.
        verified: (…, H, W) bool, True where a human set or checked the label; None = every label
            is a human label. Other labelled pixels are pseudo-labels.
        confidence: (…, H, W) float in [0, 1], the ensemble confidence of each pseudo-label;
            None = pseudo-labels were thresholded already.
        threshold: pseudo-labels below this confidence get weight 0.
        pseudo_weight: the weight of a pseudo-label at or above ``threshold``.
    """
    labels = labels.long()
    weight = ((labels != UNLABELLED) & (labels != void_id) & ~void).float()
    if verified is None:
        return weight
    pseudo = torch.full_like(weight, pseudo_weight)
    if confidence is not None:
        pseudo = torch.where(confidence >= threshold, pseudo, torch.zeros_like(pseudo))
    return torch.where(verified, weight, weight * pseudo)


def dice_ce_loss(
    logits: torch.Tensor,
    labels: torch.Tensor,
    weight: torch.Tensor,
    *,
    void_id: int,
    dice_share: float = 0.5,
    eps: float = 1.0e-6,
) -> torch.Tensor:
    """``dice_share`` · Dice + (1 − ``dice_share``) · CE over weighted pixels (scalar tensor).

    Args:
        logits: (B, K, h, w) raw network outputs (any float dtype; computed in float32).
        labels: (B, h, w) integer class ids (any value where ``weight`` is 0).
        weight: (B, h, w) float32 >= 0, from ``pixel_weights`` times the tile-core mask.

    CE is the weighted mean of −log p(label). Dice is Eq. S2 per class, Σw·p·g over
    (Σw·p + Σw·g), averaged over the classes present (weight > 0) in the batch; it is 0 (and only
    CE remains) when no pixel has weight.
    """
    k = logits.shape[1]
    logp = F.log_softmax(void_logits(logits, void_id), dim=1)
    target = torch.where(weight > 0, labels.long(), torch.zeros_like(labels, dtype=torch.long))
    target = target.clamp(0, k - 1)
    total = weight.sum()
    nll = -logp.gather(1, target[:, None]).squeeze(1)
    ce = (weight * nll).sum() / total.clamp_min(eps)

    prob = logp.exp()
    onehot = F.one_hot(target, k).permute(0, 3, 1, 2).float()
    w = weight[:, None]
    inter = (w * prob * onehot).sum(dim=(0, 2, 3))
    denom = (w * prob).sum(dim=(0, 2, 3)) + (w * onehot).sum(dim=(0, 2, 3))
    present = (w * onehot).sum(dim=(0, 2, 3)) > 0
    if not bool(present.any()):
        return (1.0 - dice_share) * ce + 0.0 * logits.sum()
    dice = 1.0 - 2.0 * inter[present] / denom[present].clamp_min(eps)
    return dice_share * dice.mean() + (1.0 - dice_share) * ce


def class_weights(
    counts: torch.Tensor,
    *,
    kind: str,
    beta: float = 0.9999,
    max_weight: float = 10.0,
) -> torch.Tensor:
    """(K,) float32 loss weight per class from (K,) labelled-pixel counts, so rare and thin classes
    are not drowned by ground and canopy.

    kind: ``"none"`` (all 1), ``"median_frequency"`` (median share / share, Eigen & Fergus) or
    ``"effective_number"`` ((1 - beta) / (1 - beta**n), Cui et al. 2019). Classes without pixels
    get 1 (they carry no loss). Weights are scaled so that the mean weight per labelled pixel is 1
    (the loss keeps its scale), clipped to ``[1 / max_weight, max_weight]`` and scaled again.
    """
    counts = counts.double()
    weight = torch.ones_like(counts)
    present = counts > 0
    if kind == "none" or not bool(present.any()):
        return weight.float()
    if kind == "median_frequency":
        share = counts[present] / counts.sum()
        weight[present] = share.median() / share
    elif kind == "effective_number":
        weight[present] = (1.0 - beta) / (1.0 - beta ** counts[present])
    else:
        raise ValueError(f"unknown class weighting {kind!r}")

    def normalise(w: torch.Tensor) -> None:
        w[present] /= (w[present] * counts[present]).sum() / counts[present].sum()

    normalise(weight)
    weight[present] = weight[present].clamp(1.0 / max_weight, max_weight)
    normalise(weight)
    return weight.float()


def lovasz_softmax(
    logits: torch.Tensor, labels: torch.Tensor, weight: torch.Tensor, *, void_id: int
) -> torch.Tensor:
    """Lovász-softmax over the pixels with weight > 0 (scalar tensor), averaged over the classes
    present among them; 0 when no pixel has weight.

    Args:
        logits: (B, K, h, w) raw network outputs (computed in float32, Void masked out).
        labels: (B, h, w) integer class ids (any value where ``weight`` is 0).
        weight: (B, h, w) float32 >= 0; only its support counts (the surrogate is of a set's IoU,
            so per-pixel weights beyond in/out have no meaning here).
    """
    k = logits.shape[1]
    prob = F.softmax(void_logits(logits, void_id), dim=1).permute(0, 2, 3, 1).reshape(-1, k)
    keep = (weight > 0).reshape(-1)
    prob, target = prob[keep], labels.long().reshape(-1)[keep]
    losses = []
    for c in torch.unique(target).tolist():
        fg = (target == c).float()
        errors, order = (fg - prob[:, c]).abs().sort(descending=True)
        losses.append(errors @ _lovasz_grad(fg[order]))
    if not losses:
        return 0.0 * logits.sum()
    return torch.stack(losses).mean()


def _lovasz_grad(fg_sorted: torch.Tensor) -> torch.Tensor:
    """(N,) gradient of the Lovász extension of the Jaccard loss at the sorted errors (Alg. 1)."""
    gts = fg_sorted.sum()
    intersection = gts - fg_sorted.cumsum(0)
    union = gts + (1.0 - fg_sorted).cumsum(0)
    jaccard = 1.0 - intersection / union
    jaccard[1:] = jaccard[1:] - jaccard[:-1].clone()
    return jaccard


def training_loss(
    logits: torch.Tensor,
    labels: torch.Tensor,
    weight: torch.Tensor,
    *,
    void_id: int,
    kind: str,
    dice_share: float = 0.5,
) -> torch.Tensor:
    """The loss named ``kind``: ``"dice_ce"`` (the paper's) or ``"lovasz_ce"`` (0.5 Lovász-softmax
    + 0.5 weighted CE; ``dice_share`` is then the Lovász share). Shapes as in ``dice_ce_loss``."""
    if kind == "dice_ce":
        return dice_ce_loss(logits, labels, weight, void_id=void_id, dice_share=dice_share)
    if kind != "lovasz_ce":
        raise ValueError(f"unknown loss {kind!r}")
    ce = dice_ce_loss(logits, labels, weight, void_id=void_id, dice_share=0.0)
    lovasz = lovasz_softmax(logits, labels, weight, void_id=void_id)
    return dice_share * lovasz + (1.0 - dice_share) * ce
