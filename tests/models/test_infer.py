"""Ensemble inference: identities of the uncertainty maps through the whole inference path."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from models.checkpoint import LoadedMember
from models.dropout import DEFAULT_MC_RATE, mc_rate
from models.infer import predict_sample, tta_views
from models.tiling import TileParams
from models.train import TrainParams, train_member
from spherelabel.schemas import ClassSchema

from .conftest import toy_scan

CPU = torch.device("cpu")


@pytest.fixture(scope="module")
def members(schema: ClassSchema) -> list[LoadedMember]:
    out = []
    for seed in (0, 1):
        params = TrainParams(
            epochs=2,
            batch_size=3,
            seed=seed,
            lr=1e-2,
            device="cpu",
            tiles=TileParams(n_tiles=3, buffer=16),
        )
        r = train_member(
            "unet_tiny", [toy_scan("a", 0)], [], schema=schema, stack="IRZ", params=params
        )
        out.append(LoadedMember(r.model, r.meta))
    return out


def test_members_that_agree_have_zero_mutual_information(members: list[LoadedMember]) -> None:
    sample = toy_scan("x", 5)
    stats = predict_sample([members[0], members[0]], sample, device=CPU)
    assert np.all(stats.mutual_info == 0)
    np.testing.assert_allclose(stats.entropy, stats.expected_entropy, atol=1e-6)
    assert np.array_equal(stats.member_labels[0], stats.member_labels[1])


def test_outputs_of_two_members(members: list[LoadedMember], schema: ClassSchema) -> None:
    sample = toy_scan("x", 5)
    stats = predict_sample(members, sample, device=CPU)
    h, w = sample.shape
    assert stats.pseudo_label.shape == (h, w) and stats.pseudo_label.dtype == np.uint8
    assert stats.member_labels.shape == (2, h, w)
    assert stats.probs.shape == (schema.num_classes, h, w)
    assert np.all(stats.mutual_info >= 0) and stats.mutual_info.max() > 0
    assert np.all(stats.entropy + 1e-6 >= stats.expected_entropy)
    # Void: exactly the pixels without a return
    assert np.array_equal(stats.pseudo_label == 0, sample.void)
    assert np.all(stats.mutual_info[sample.void] == 0) and np.all(
        stats.confidence[sample.void] == 1
    )
    np.testing.assert_allclose(stats.confidence, stats.probs.max(axis=0), atol=1e-6)


def test_paper_mean_logit_combination(members: list[LoadedMember]) -> None:
    sample = toy_scan("x", 5)
    stats = predict_sample(members, sample, device=CPU, combine="mean_logit")
    assert stats.combine == "mean_logit"
    np.testing.assert_allclose(stats.probs.sum(axis=0), 1.0, atol=1e-5)
    assert np.array_equal(stats.pseudo_label == 0, sample.void)


def test_tta_views_are_identity_mirror_then_rolls() -> None:
    assert tta_views(1, 360) == [(0, False)]
    assert tta_views(4, 360) == [(0, False), (0, True), (180, False), (180, True)]
    assert tta_views(3, 90) == [(0, False), (0, True), (45, False)]


def test_test_time_views_of_a_per_pixel_model_agree(
    members: list[LoadedMember], schema: ClassSchema
) -> None:
    """A 1 x 1 convolution commutes with azimuth rolls and mirrors: its views are identical, so
    TTA adds no uncertainty and changes no label; a real member's views do disagree."""
    torch.manual_seed(0)
    meta = members[0].meta
    conv = torch.nn.Conv2d(meta.inputs.in_channels, schema.num_classes, 1).eval()
    pixel = LoadedMember(conv, meta)
    sample = toy_scan("x", 5)
    one = predict_sample([pixel, members[0]], sample, device=CPU)
    four = predict_sample([pixel], sample, device=CPU, views=4)
    alone = predict_sample([pixel], sample, device=CPU)
    np.testing.assert_allclose(four.mutual_info, 0.0, atol=1e-5)
    np.testing.assert_allclose(four.probs, alone.probs, atol=1e-5)
    assert four.member_labels.shape == alone.member_labels.shape
    assert np.array_equal(four.member_labels, alone.member_labels)
    real = predict_sample(members, sample, device=CPU, views=4)
    assert real.member_labels.shape[0] == 2
    assert real.mutual_info.max() > 0 and one.pseudo_label.shape == real.pseudo_label.shape


def test_mc_dropout_samples_disagree_and_leave_the_member_deterministic(
    members: list[LoadedMember],
) -> None:
    """Dropout kept on at inference: the passes differ (MI > 0 from one member), the mean stays
    a probability map, and afterwards the member answers deterministically again."""
    sample = toy_scan("x", 5)
    alone = predict_sample([members[0]], sample, device=CPU)
    assert np.all(alone.mutual_info == 0)
    mc = predict_sample([members[0]], sample, device=CPU, mc_samples=3, mc_rate=0.3)
    assert mc.mutual_info.max() > 0 and mc.member_labels.shape[0] == 1
    np.testing.assert_allclose(mc.probs.sum(axis=0), 1.0, atol=1e-5)
    again = predict_sample([members[0]], sample, device=CPU)
    np.testing.assert_allclose(again.probs, alone.probs, atol=1e-6)


def test_training_with_head_dropout_records_the_rate(schema: ClassSchema) -> None:
    params = TrainParams(
        epochs=1,
        batch_size=3,
        device="cpu",
        head_dropout=0.2,
        loss="lovasz_ce",
        tiles=TileParams(n_tiles=3, buffer=16),
    )
    r = train_member("unet_tiny", [toy_scan("a", 0)], [], schema=schema, stack="IRZ", params=params)
    assert r.meta.train["head_dropout"] == 0.2 and r.meta.train["loss"] == "lovasz_ce"
    head = r.model.segmentation_head
    # the saved member is a plain smp model
    assert isinstance(head, torch.nn.Module) and not head._forward_pre_hooks
    assert mc_rate(r.meta.train) == 0.2 and mc_rate({}) == DEFAULT_MC_RATE
