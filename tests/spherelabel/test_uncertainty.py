"""Ensemble statistics: the BALD identities, the paper's mean-logit variant, Void handling."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from spherelabel.uncertainty import ensemble_stats


def _softmax(z: np.ndarray) -> np.ndarray:
    e = np.exp(z - z.max(axis=1, keepdims=True))
    return (e / e.sum(axis=1, keepdims=True)).astype(np.float32)


def _reference(p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """float64 entropy, expected entropy and MI written straight from the definitions."""
    p = p.astype(np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        xlogx = np.where(p > 0, p * np.log(p), 0.0)
        mean = p.mean(axis=0)
        hmean = -np.where(mean > 0, mean * np.log(mean), 0.0).sum(axis=0)
    expected = -xlogx.sum(axis=1).mean(axis=0)
    return hmean, expected, hmean - expected


def test_agreeing_members_have_zero_mutual_information() -> None:
    rng = np.random.default_rng(0)
    one = _softmax(rng.normal(size=(1, 5, 8, 9)))
    stats = ensemble_stats(np.repeat(one, 3, axis=0), np.zeros((8, 9), bool))
    assert np.all(stats.mutual_info >= 0)
    assert np.allclose(stats.mutual_info, 0.0, atol=1e-6)
    assert np.allclose(stats.entropy, stats.expected_entropy, atol=1e-6)
    assert np.array_equal(stats.pseudo_label, one[0].argmax(axis=0))


def test_disagreeing_members_have_positive_mutual_information() -> None:
    p = np.zeros((2, 3, 1, 1), np.float32)
    p[0, 1] = 1.0  # member 0 sure of class 1
    p[1, 2] = 1.0  # member 1 sure of class 2
    stats = ensemble_stats(p, np.zeros((1, 1), bool))
    # mean (0, .5, .5): H = log 2, each member H = 0, so MI = log 2 exactly
    assert stats.entropy[0, 0] == pytest.approx(math.log(2), rel=1e-6)
    assert stats.expected_entropy[0, 0] == pytest.approx(0.0, abs=1e-6)
    assert stats.mutual_info[0, 0] == pytest.approx(math.log(2), rel=1e-6)
    assert stats.mutual_info_normalised[0, 0] == pytest.approx(math.log(2) / math.log(3), rel=1e-6)
    assert stats.confidence[0, 0] == pytest.approx(0.5)
    assert stats.pseudo_label[0, 0] == 1  # tie: first maximum, as np.argmax
    assert stats.member_labels[:, 0, 0].tolist() == [1, 2]


def test_matches_float64_reference_and_shapes() -> None:
    rng = np.random.default_rng(1)
    p = _softmax(rng.normal(scale=2.0, size=(3, 6, 20, 30)))
    stats = ensemble_stats(p, np.zeros((20, 30), bool))
    h, eh, mi = _reference(p)
    assert np.allclose(stats.entropy, h, atol=1e-5)
    assert np.allclose(stats.expected_entropy, eh, atol=1e-5)
    assert np.allclose(stats.mutual_info, np.maximum(mi, 0), atol=1e-5)
    assert np.allclose(stats.probs, p.mean(axis=0), atol=1e-6)
    assert np.array_equal(stats.pseudo_label, p.mean(axis=0).argmax(axis=0))
    assert np.array_equal(stats.member_labels, p.argmax(axis=1))
    assert np.allclose(stats.confidence, p.mean(axis=0).max(axis=0))
    assert stats.probs.dtype == np.float32 and stats.probs.shape == (6, 20, 30)
    assert stats.pseudo_label.dtype == np.uint8 and stats.member_labels.shape == (3, 20, 30)
    for m in (stats.confidence, stats.entropy, stats.expected_entropy, stats.mutual_info):
        assert m.dtype == np.float32 and m.shape == (20, 30)
    assert stats.num_classes == 6 and stats.num_members == 3


@settings(max_examples=60, deadline=None)
@given(
    m=st.integers(1, 4),
    k=st.integers(2, 7),
    scale=st.floats(0.01, 30.0),
    seed=st.integers(0, 2**32 - 1),
    sparse=st.booleans(),
)
def test_bald_identities_hold_for_random_probabilities(
    m: int, k: int, scale: float, seed: int, sparse: bool
) -> None:
    rng = np.random.default_rng(seed)
    p = _softmax(rng.normal(scale=scale, size=(m, k, 4, 5)))
    if sparse:  # exact zeros and ones, where 0 log 0 must be 0
        p = np.where((p < 0.2) & (p < p.max(axis=1, keepdims=True)), 0.0, p)
        p = (p / p.sum(axis=1, keepdims=True)).astype(np.float32)
    stats = ensemble_stats(p, np.zeros((4, 5), bool))
    eps = 1e-5
    assert np.all(stats.mutual_info >= 0.0)
    assert np.all(stats.entropy >= -eps) and np.all(stats.entropy <= math.log(k) + eps)
    assert np.all(stats.expected_entropy >= -eps)
    assert np.all(stats.expected_entropy <= math.log(k) + eps)
    assert np.all(stats.mutual_info <= stats.entropy + eps)
    assert np.all(stats.entropy_normalised <= 1.0 + eps)
    assert np.all(np.isfinite(stats.mutual_info))
    if m == 1:
        assert np.allclose(stats.mutual_info, 0.0, atol=1e-6)


def test_void_pixels_are_certain_void() -> None:
    rng = np.random.default_rng(2)
    p = _softmax(rng.normal(size=(3, 4, 6, 7)))
    void = np.zeros((6, 7), bool)
    void[2:4, 1:5] = True
    stats = ensemble_stats(p, void)
    assert np.all(stats.pseudo_label[void] == 0)
    assert np.all(stats.member_labels[:, void] == 0)
    assert np.all(stats.confidence[void] == 1.0)
    assert np.all(stats.probs[0, void] == 1.0) and np.all(stats.probs[1:, void] == 0.0)
    for u in (stats.entropy, stats.expected_entropy, stats.mutual_info):
        assert np.all(u[void] == 0.0)
    assert np.array_equal(stats.void, void)
    other = ensemble_stats(p, void, void_class=3)
    assert np.all(other.pseudo_label[void] == 3)
    assert np.array_equal(stats.pseudo_label[~void], p.mean(axis=0).argmax(axis=0)[~void])


def test_mean_logit_reproduces_the_paper_and_can_go_negative() -> None:
    # both members favour class 0 but hedge on different runners-up; averaging the logits
    # cancels the hedges, so softmax(mean z) is sharper than either member: H < E[H], MI < 0
    z = np.array([[4.0, 0.0, 3.0], [4.0, 3.0, 0.0]], np.float32).reshape(2, 3, 1, 1)
    p = _softmax(z)
    stats = ensemble_stats(p, np.zeros((1, 1), bool), combine="mean_logit", member_logits=z)
    mean_z = z.mean(axis=0)
    q = np.exp(mean_z) / np.exp(mean_z).sum(axis=0)
    h_paper = -(q * np.log(q)).sum(axis=0)
    eh = -(p * np.log(p)).sum(axis=1).mean(axis=0)
    assert np.allclose(stats.probs, q, atol=1e-6)
    assert stats.mutual_info[0, 0] == pytest.approx(float((h_paper - eh)[0, 0]), abs=1e-6)
    assert stats.mutual_info[0, 0] < 0  # the flaw DESIGN.md names; not clipped
    assert stats.pseudo_label[0, 0] == 0
    bald = ensemble_stats(p, np.zeros((1, 1), bool))
    assert bald.mutual_info[0, 0] > 0


def test_bad_inputs_raise() -> None:
    p = np.full((2, 3, 4, 5), 1 / 3, np.float32)
    with pytest.raises(ValueError, match="void"):
        ensemble_stats(p, np.zeros((4, 4), bool))
    with pytest.raises(ValueError, match="member_logits"):
        ensemble_stats(p, np.zeros((4, 5), bool), combine="mean_logit")
    with pytest.raises(ValueError, match=r"\(M, K, H, W\)"):
        ensemble_stats(p[0], np.zeros((4, 5), bool))
    with pytest.raises(ValueError, match="combine"):
        ensemble_stats(p, np.zeros((4, 5), bool), combine="median")  # type: ignore[arg-type]
