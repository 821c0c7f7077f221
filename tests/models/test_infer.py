"""Ensemble inference: identities of the uncertainty maps through the whole inference path."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from models.checkpoint import LoadedMember
from models.infer import predict_sample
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
