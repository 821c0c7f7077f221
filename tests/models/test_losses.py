"""Dice + CE loss: the paper's formula, per-pixel weights, no gradient where nothing is learnt."""

from __future__ import annotations

import math

import pytest
import torch

from models.losses import (
    class_weights,
    dice_ce_loss,
    lovasz_softmax,
    pixel_weights,
    training_loss,
)

VOID = 0


def test_ignored_void_and_padding_pixels_get_no_gradient() -> None:
    torch.manual_seed(0)
    labels = torch.randint(1, 6, (2, 8, 10))
    labels[0, :2] = 255  # not labelled
    void = torch.zeros(2, 8, 10, dtype=torch.bool)
    void[1, :, :3] = True  # no return
    labels[void] = VOID
    weight = pixel_weights(labels, void, void_id=VOID)
    weight[:, -1] = 0.0  # e.g. a tile buffer
    logits = torch.randn(2, 6, 8, 10, requires_grad=True)
    dice_ce_loss(logits, labels, weight, void_id=VOID).backward()
    grad = logits.grad.abs().sum(dim=1)
    assert torch.all(grad[weight == 0] == 0)
    assert torch.all(grad[weight > 0] > 0)
    assert torch.all(logits.grad[:, VOID] == 0)  # Void never competes


def test_loss_is_half_dice_half_cross_entropy() -> None:
    torch.manual_seed(1)
    labels = torch.randint(1, 4, (1, 5, 7))
    weight = torch.ones(1, 5, 7)
    logits = torch.randn(1, 4, 5, 7)
    p = torch.softmax(logits[:, 1:], 1)  # Void (class 0) is not a candidate
    p = torch.cat([torch.zeros(1, 1, 5, 7), p], 1)
    g = torch.nn.functional.one_hot(labels, 4).permute(0, 3, 1, 2).float()
    ce = -torch.log((g * p).sum(1)).mean()
    present = [c for c in range(4) if g[:, c].sum() > 0]
    dice = [1 - 2 * (p[:, c] * g[:, c]).sum() / (p[:, c].sum() + g[:, c].sum()) for c in present]
    expected = 0.5 * torch.stack(dice).mean() + 0.5 * ce
    got = dice_ce_loss(logits, labels, weight, void_id=VOID)
    assert math.isclose(float(got), float(expected), rel_tol=1e-5)


def test_pseudo_labels_count_less_and_only_when_confident() -> None:
    labels = torch.tensor([[1, 2, 3, 255, 0]])
    void = torch.tensor([[False, False, False, False, True]])
    verified = torch.tensor([[True, False, False, False, False]])
    confidence = torch.tensor([[1.0, 0.95, 0.5, 0.99, 1.0]])
    w = pixel_weights(
        labels,
        void,
        void_id=VOID,
        verified=verified,
        confidence=confidence,
        threshold=0.9,
        pseudo_weight=0.25,
    )
    assert w.tolist() == [[1.0, 0.25, 0.0, 0.0, 0.0]]


def test_loss_without_any_weighted_pixel_is_zero_and_finite() -> None:
    logits = torch.randn(1, 3, 4, 4, requires_grad=True)
    loss = dice_ce_loss(
        logits, torch.zeros(1, 4, 4, dtype=torch.long), torch.zeros(1, 4, 4), void_id=VOID
    )
    loss.backward()
    assert float(loss.detach()) == 0.0 and torch.all(logits.grad == 0)


def test_class_weights_favour_rare_classes_and_keep_the_loss_scale() -> None:
    counts = torch.tensor([0.0, 9000.0, 900.0, 90.0])
    for kind in ("median_frequency", "effective_number"):
        w = class_weights(counts, kind=kind, max_weight=50.0)
        assert w[3] > w[2] > w[1]
        assert w[0] == 1.0  # no pixels: no loss either way
        mean = float((w[1:] * counts[1:]).sum() / counts[1:].sum())
        assert mean == pytest.approx(1.0, rel=1e-5)
    capped = class_weights(counts, kind="median_frequency", max_weight=2.0)
    assert float(capped[3] / capped[1]) <= 4.0 + 1e-5  # at most 2 / (1/2)
    assert torch.all(class_weights(counts, kind="none") == 1.0)
    with pytest.raises(ValueError, match="unknown class weighting"):
        class_weights(counts, kind="inverse")


def test_lovasz_softmax_is_zero_for_a_perfect_prediction_and_grows_with_errors() -> None:
    labels = torch.tensor([[[1, 1, 2, 3], [2, 2, 3, 3]]])
    weight = torch.ones(1, 2, 4)
    onehot = torch.nn.functional.one_hot(labels, 4).permute(0, 3, 1, 2).float()
    perfect = lovasz_softmax(onehot * 50.0, labels, weight, void_id=VOID)
    assert float(perfect) == pytest.approx(0.0, abs=1e-6)
    wrong = onehot.clone()
    wrong[0, :, 0, 0] = torch.tensor([0.0, 0.0, 1.0, 0.0])  # one pixel of class 1 called 2
    one_error = lovasz_softmax(wrong * 50.0, labels, weight, void_id=VOID)
    # class 1: IoU 1/2 -> loss 1/2; class 2: IoU 3/4 -> 1/4; class 3: 0. Mean over 3 classes.
    assert float(one_error) == pytest.approx((0.5 + 0.25) / 3, abs=1e-4)


def test_lovasz_ce_sees_only_weighted_pixels_and_never_void() -> None:
    torch.manual_seed(2)
    labels = torch.randint(1, 5, (2, 6, 8))
    void = torch.zeros(2, 6, 8, dtype=torch.bool)
    void[0, :, :2] = True
    labels[void] = VOID
    weight = pixel_weights(labels, void, void_id=VOID)
    logits = torch.randn(2, 5, 6, 8, requires_grad=True)
    loss = training_loss(logits, labels, weight, void_id=VOID, kind="lovasz_ce")
    loss.backward()
    grad = logits.grad.abs().sum(dim=1)
    assert torch.all(grad[weight == 0] == 0) and torch.all(grad[weight > 0] > 0)
    assert torch.all(logits.grad[:, VOID] == 0)
    none = training_loss(logits, labels, torch.zeros_like(weight), void_id=VOID, kind="lovasz_ce")
    assert float(none.detach()) == 0.0
    with pytest.raises(ValueError, match="unknown loss"):
        training_loss(logits, labels, weight, void_id=VOID, kind="focal")
