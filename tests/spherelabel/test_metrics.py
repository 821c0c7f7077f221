"""Metrics: hand-computed cases, the ignore id, and cross-checks against scikit-learn."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sklearn import metrics as skm
from sklearn.calibration import calibration_curve

from spherelabel.errors import LabelError
from spherelabel.metrics import (
    auprc,
    calibration,
    confusion_matrix,
    error_mask,
    f1,
    iou,
    macc,
    map_entropy,
    miou,
    oacc,
    pr_curve,
    precision,
    recall,
    summary,
)

# 3 x 4 hand example, classes 0 (Void) 1 2 3; class 3 appears nowhere; one pixel unlabelled
TARGET = np.array([[0, 0, 1, 1], [1, 1, 2, 2], [2, 2, 255, 0]], np.uint8)
PRED = np.array([[0, 1, 1, 1], [1, 2, 2, 2], [2, 0, 0, 0]], np.uint8)


def test_confusion_matrix_by_hand() -> None:
    cm = confusion_matrix(PRED, TARGET, 4)
    # rows = target, cols = prediction; the 255 pixel is skipped
    expected = np.array([[2, 1, 0, 0], [0, 3, 1, 0], [1, 0, 3, 0], [0, 0, 0, 0]])
    assert cm.dtype == np.int64
    assert np.array_equal(cm, expected)
    assert cm.sum() == 11


def test_scores_by_hand() -> None:
    cm = confusion_matrix(PRED, TARGET, 4)
    assert oacc(cm) == pytest.approx(8 / 11)
    # recall: 2/3, 3/4, 3/4, NaN (class 3 absent from target)
    assert np.allclose(recall(cm)[:3], [2 / 3, 3 / 4, 3 / 4]) and math.isnan(recall(cm)[3])
    assert macc(cm) == pytest.approx((2 / 3 + 3 / 4 + 3 / 4) / 3)
    assert macc(cm, include_void=False) == pytest.approx(3 / 4)
    # precision: 2/3, 3/4, 3/4 (class 2 predicted 4 times, 3 right), NaN
    assert np.allclose(precision(cm)[:3], [2 / 3, 3 / 4, 3 / 4]) and math.isnan(precision(cm)[3])
    # IoU: 2/(3+3-2) = 1/2, 3/(4+4-3) = 3/5, 3/(4+4-3) = 3/5, NaN (absent from both)
    per_class = iou(cm)
    assert np.allclose(per_class[:3], [1 / 2, 3 / 5, 3 / 5]) and math.isnan(per_class[3])
    assert miou(cm) == pytest.approx((1 / 2 + 3 / 5 + 3 / 5) / 3)
    assert miou(cm, include_void=False) == pytest.approx(3 / 5)
    # F1 = 2TP / (2TP + FP + FN): 4/6, 6/8, 6/8
    assert np.allclose(f1(cm)[:3], [4 / 6, 6 / 8, 6 / 8]) and math.isnan(f1(cm)[3])


def test_class_predicted_but_absent_from_target_counts_in_miou() -> None:
    target = np.array([1, 1, 1, 1])
    pred = np.array([1, 1, 1, 2])
    cm = confusion_matrix(pred, target, 3)
    assert iou(cm)[2] == 0.0  # FP only: IoU 0, not NaN, so it pulls the mean down
    assert math.isnan(iou(cm)[0])
    assert miou(cm) == pytest.approx((3 / 4 + 0.0) / 2)
    assert math.isnan(recall(cm)[2]) and precision(cm)[2] == 0.0


def test_ignore_and_mask() -> None:
    target = np.array([255, 255, 1, 2], np.uint8)
    pred = np.array([1, 2, 1, 1], np.uint8)
    assert confusion_matrix(pred, target, 3).sum() == 2
    masked = confusion_matrix(pred, target, 3, mask=np.array([True, True, True, False]))
    assert masked.sum() == 1 and masked[1, 1] == 1
    # ignore=None counts 255 as a class id, which is then out of range
    with pytest.raises(LabelError, match="255"):
        confusion_matrix(pred, target, 3, ignore=None)
    errors, valid = error_mask(pred, target)
    assert valid.tolist() == [False, False, True, True]
    assert errors.tolist() == [False, False, False, True]


def test_bad_labels_raise_label_error() -> None:
    with pytest.raises(LabelError, match="shape"):
        confusion_matrix(np.zeros((2, 2), np.uint8), np.zeros((2, 3), np.uint8), 3)
    with pytest.raises(LabelError, match="prediction holds ids \\[7\\]"):
        confusion_matrix(np.array([7]), np.array([0]), 3)
    with pytest.raises(LabelError, match="prediction holds ids \\[255\\]"):
        confusion_matrix(np.array([255]), np.array([0]), 3)


def test_empty_matrix_gives_nan() -> None:
    cm = confusion_matrix(np.array([1]), np.array([255]), 3)
    assert cm.sum() == 0
    assert math.isnan(oacc(cm)) and math.isnan(miou(cm)) and math.isnan(macc(cm))
    out = summary(cm)
    assert out["oacc"] is None and out["iou"] == [None, None, None]


def test_summary_is_json_ready() -> None:
    import json

    out = summary(confusion_matrix(PRED, TARGET, 4))
    text = json.dumps(out)
    assert "NaN" not in text
    assert out["miou_no_void"] == pytest.approx(3 / 5)
    assert out["pixels"] == 11


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), c=st.integers(2, 8), n=st.integers(1, 400))
def test_confusion_and_scores_match_sklearn(seed: int, c: int, n: int) -> None:
    rng = np.random.default_rng(seed)
    target = rng.integers(0, c, n)
    pred = np.where(rng.random(n) < 0.6, target, rng.integers(0, c, n))
    labels = list(range(c))
    cm = confusion_matrix(pred, target, c)
    assert np.array_equal(cm, skm.confusion_matrix(target, pred, labels=labels))
    assert oacc(cm) == pytest.approx(skm.accuracy_score(target, pred))
    present = np.isin(labels, np.union1d(target, pred))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # sklearn warns about absent classes
        jac = skm.jaccard_score(target, pred, labels=labels, average=None, zero_division=0)
        p, r, f, _ = skm.precision_recall_fscore_support(
            target, pred, labels=labels, zero_division=0
        )
        balanced = skm.balanced_accuracy_score(target, pred)
    assert np.allclose(iou(cm)[present], jac[present])
    assert miou(cm) == pytest.approx(jac[present].mean())
    assert np.allclose(f1(cm)[present], f[present])
    in_target = np.isin(labels, target)
    assert np.allclose(recall(cm)[in_target], r[in_target])
    predicted = np.isin(labels, pred)
    assert np.allclose(precision(cm)[predicted], p[predicted])
    assert macc(cm) == pytest.approx(balanced)


def test_average_precision_by_hand() -> None:
    # scores 0.9 (error) 0.8 (ok) 0.7 (error) 0.1 (ok): P@1 = 1, P@3 = 2/3
    score = np.array([0.9, 0.8, 0.7, 0.1])
    errors = np.array([True, False, True, False])
    curve = pr_curve(score, errors)
    assert curve.average_precision == pytest.approx(0.5 * 1 + 0.5 * 2 / 3)
    assert curve.thresholds.tolist() == [0.9, 0.8, 0.7, 0.1]
    assert np.allclose(curve.recall, [0.5, 0.5, 1.0, 1.0])
    assert np.allclose(curve.precision, [1.0, 0.5, 2 / 3, 0.5])
    assert curve.positives == 2
    # ties: all pixels share one score, so precision = base rate and AP = base rate
    assert auprc(np.ones(4), errors) == pytest.approx(0.5)
    # a perfect detector
    assert auprc(errors.astype(float), errors) == pytest.approx(1.0)
    # no error at all: undefined
    assert math.isnan(auprc(score, np.zeros(4, bool)))


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(2, 500), levels=st.integers(2, 50))
def test_average_precision_matches_sklearn(seed: int, n: int, levels: int) -> None:
    rng = np.random.default_rng(seed)
    errors = rng.random(n) < 0.3
    errors[0] = True
    # quantised scores make ties, the case where step-wise AP implementations differ
    score = np.round(rng.random(n) * levels + errors * rng.random() * levels) / levels
    mask = rng.random(n) < 0.9
    mask[0] = True
    curve = pr_curve(score, errors, mask=mask)
    ap = skm.average_precision_score(errors[mask], score[mask])
    assert curve.average_precision == pytest.approx(ap, abs=1e-12)
    sk_p, sk_r, sk_t = skm.precision_recall_curve(errors[mask], score[mask])
    assert np.allclose(curve.thresholds, sk_t[::-1])
    assert np.allclose(curve.precision, sk_p[:-1][::-1])
    assert np.allclose(curve.recall, sk_r[:-1][::-1])


def test_pr_points_are_thinned_for_display() -> None:
    rng = np.random.default_rng(3)
    score = rng.random((50, 60))
    errors = rng.random((50, 60)) < 0.2
    curve = pr_curve(score, errors)
    pts = curve.points(max_points=100)
    assert len(pts["recall"]) == 100
    assert pts["recall"][-1] == 1.0 and pts["threshold"][0] == curve.thresholds[0]
    assert len(curve.points(None)["recall"]) == 3000


def test_nonfinite_score_is_rejected() -> None:
    with pytest.raises(ValueError, match="NaN"):
        pr_curve(np.array([0.1, np.nan]), np.array([True, False]))
    assert auprc(np.array([0.1, np.nan]), np.array([True, False]), mask=np.array([1, 0], bool))


def test_map_entropy_by_hand() -> None:
    # a binary error map with 1/4 errors: H = -(1/4 log 1/4 + 3/4 log 3/4)
    err = np.array([[1, 0], [0, 0]], np.uint8)
    h = -(0.25 * math.log(0.25) + 0.75 * math.log(0.75))
    assert map_entropy(err, bins=2, value_range=(0, 1)) == pytest.approx(h)
    assert map_entropy(err, bins=2, value_range=(0, 1), base=2) == pytest.approx(h / math.log(2))
    # four equally filled bins: log 4; a constant map: 0; nothing counted: NaN
    assert map_entropy(np.array([0.1, 0.3, 0.6, 0.9]), bins=4, value_range=(0, 1)) == (
        pytest.approx(math.log(4))
    )
    assert map_entropy(np.full((3, 3), 0.7), bins=10) == 0.0
    assert math.isnan(map_entropy(err, bins=2, mask=np.zeros((2, 2), bool)))
    # mask and NaN values are not counted
    v = np.array([0.0, 1.0, np.nan, 1.0])
    assert map_entropy(v, bins=2, mask=np.array([True, True, True, False])) == (
        pytest.approx(math.log(2))
    )


def test_calibration_by_hand() -> None:
    conf = np.array([0.1, 0.2, 0.55, 0.6, 0.9, 1.0])
    correct = np.array([False, True, True, False, True, True])
    cal = calibration(conf, correct, bins=2)
    # bin (0, .5]: conf .15, acc .5, n 2; bin (.5, 1]: conf .7625, acc .75, n 4
    assert cal.count.tolist() == [2, 4]
    assert np.allclose(cal.confidence, [0.15, 0.7625])
    assert np.allclose(cal.accuracy, [0.5, 0.75])
    assert cal.ece == pytest.approx(2 / 6 * 0.35 + 4 / 6 * 0.0125)
    assert cal.mce == pytest.approx(0.35)
    # right-closed bins: 0.5 falls in the lower bin, 0 in the first
    edge = calibration(np.array([0.0, 0.5]), np.array([True, True]), bins=2)
    assert edge.count.tolist() == [2, 0] and math.isnan(edge.accuracy[1])
    assert edge.to_dict()["accuracy"] == [1.0, None]
    # perfect calibration
    assert calibration(np.ones(5), np.ones(5, bool)).ece == 0.0


def test_calibration_matches_sklearn_reliability_curve() -> None:
    rng = np.random.default_rng(4)
    conf = rng.random(2000)
    correct = rng.random(2000) < conf**1.5
    cal = calibration(conf, correct, bins=10)
    prob_true, prob_pred = calibration_curve(correct, conf, n_bins=10, strategy="uniform")
    filled = cal.count > 0
    assert np.allclose(cal.accuracy[filled], prob_true)
    assert np.allclose(cal.confidence[filled], prob_pred)
    with pytest.raises(ValueError, match="within"):
        calibration(np.array([1.5]), np.array([True]))
