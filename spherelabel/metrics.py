"""Segmentation and uncertainty metrics of the paper's Table eval-metrics, numpy only.

Conventions:
- Label maps are integer arrays of any shape (usually (H, W) uint8); ``ignore`` (255, "not
  labelled") in the *target* removes a pixel; ``mask`` (bool, True = count) restricts further.
- The confusion matrix is (C, C) int64 with rows = target (true) and columns = prediction, as
  sklearn's ``confusion_matrix``. Scores take a confusion matrix so scans can be summed first.
- A class absent from both target and prediction has IoU (and F1) NaN and is left out of the
  means; a class absent from the target has recall NaN (left out of mAcc); a class never predicted
  has precision NaN (sklearn reports 0 with a warning there). An empty matrix gives NaN scores.
- oAcc is the fraction of correctly labelled pixels, trace / total. (The paper's table writes
  sum TP / sum (TP + FP + FN), which is not that fraction; its text defines the fraction.)
- AUPRC is the step-wise average precision sum_j (R_j - R_{j-1}) P_j over distinct thresholds,
  identical to sklearn's ``average_precision_score``; errors are the positives, higher
  uncertainty = more likely an error.
- Entropies are in nats unless ``base`` says otherwise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import LabelError

IGNORE = 255


def _counted(shape: tuple[int, ...], mask: np.ndarray | None) -> np.ndarray:
    if mask is None:
        return np.ones(shape, dtype=bool)
    if mask.shape != shape:
        raise LabelError(f"mask has shape {mask.shape}, labels have {shape}")
    return np.asarray(mask, dtype=bool)


def confusion_matrix(
    pred: np.ndarray,
    target: np.ndarray,
    num_classes: int,
    *,
    ignore: int | None = IGNORE,
    mask: np.ndarray | None = None,
) -> np.ndarray:
    """(C, C) int64 counts, rows = target class, columns = predicted class.

    pred, target: integer label maps of one shape; pixels where ``target == ignore`` or ``mask`` is
    False are not counted. A counted pixel whose prediction or target is outside 0..C-1 raises
    LabelError (a prediction may not be ``ignore``).
    """
    if pred.shape != target.shape:
        raise LabelError(f"prediction shape {pred.shape} differs from target shape {target.shape}")
    keep = _counted(target.shape, mask)
    if ignore is not None:
        keep &= target != ignore
    t = target[keep].astype(np.int64)
    p = pred[keep].astype(np.int64)
    for name, values in (("target", t), ("prediction", p)):
        if values.size and (values.min() < 0 or values.max() >= num_classes):
            bad = np.unique(values[(values < 0) | (values >= num_classes)])[:5].tolist()
            raise LabelError(f"{name} holds ids {bad} outside 0..{num_classes - 1}")
    counts = np.bincount(t * num_classes + p, minlength=num_classes * num_classes)
    return counts.reshape(num_classes, num_classes)


def _ratio(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    out = np.full(num.shape, np.nan)
    np.divide(num, den, out=out, where=den > 0)
    return out


def _classes(cm: np.ndarray, include_void: bool, void_class: int) -> np.ndarray:
    keep = np.ones(cm.shape[0], dtype=bool)
    if not include_void:
        keep[void_class] = False
    return keep


def _nanmean(values: np.ndarray) -> float:
    finite = values[~np.isnan(values)]
    return float(finite.mean()) if finite.size else math.nan


def oacc(cm: np.ndarray) -> float:
    """Overall accuracy: correctly labelled pixels / counted pixels (NaN when none)."""
    total = cm.sum()
    return float(np.trace(cm) / total) if total else math.nan


def recall(cm: np.ndarray) -> np.ndarray:
    """(C,) float64 per-class accuracy TP / (TP + FN); NaN for classes absent from the target."""
    return _ratio(np.diag(cm), cm.sum(axis=1))


def precision(cm: np.ndarray) -> np.ndarray:
    """(C,) float64 TP / (TP + FP); NaN for classes never predicted."""
    return _ratio(np.diag(cm), cm.sum(axis=0))


def f1(cm: np.ndarray) -> np.ndarray:
    """(C,) float64 2 TP / (2 TP + FP + FN); NaN for classes absent from target and prediction."""
    tp = np.diag(cm)
    return _ratio(2 * tp, cm.sum(axis=0) + cm.sum(axis=1))


def iou(cm: np.ndarray) -> np.ndarray:
    """(C,) float64 TP / (TP + FP + FN); NaN for classes absent from target and prediction."""
    tp = np.diag(cm)
    return _ratio(tp, cm.sum(axis=0) + cm.sum(axis=1) - tp)


def oacc_no_void(cm: np.ndarray, void_class: int = 0) -> float:
    """Overall accuracy over pixels whose target is not Void (Void is known from the density map
    and would be scored correct for free); NaN when there are none."""
    keep = np.ones(cm.shape[0], dtype=bool)
    keep[void_class] = False
    total = cm[keep].sum()
    return float(np.trace(cm[np.ix_(keep, keep)]) / total) if total else math.nan


def macc(cm: np.ndarray, *, include_void: bool = True, void_class: int = 0) -> float:
    """Mean per-class recall over classes present in the target (optionally without Void)."""
    return _nanmean(recall(cm)[_classes(cm, include_void, void_class)])


def miou(cm: np.ndarray, *, include_void: bool = True, void_class: int = 0) -> float:
    """Mean IoU over classes present in target or prediction (optionally without Void)."""
    return _nanmean(iou(cm)[_classes(cm, include_void, void_class)])


def summary(cm: np.ndarray, *, void_class: int | None = 0) -> dict[str, object]:
    """JSON-ready dict of every confusion-matrix score; NaN becomes None.

    void_class: the schema's Void id for ``miou_no_void`` / ``macc_no_void`` / ``oacc_no_void``
    (None: no such keys).
    """

    def clean(values: np.ndarray) -> list[float | None]:
        return [None if math.isnan(v) else float(v) for v in values]

    def scalar(value: float) -> float | None:
        return None if math.isnan(value) else value

    out: dict[str, object] = {
        "pixels": int(cm.sum()),
        "oacc": scalar(oacc(cm)),
        "macc": scalar(macc(cm)),
        "miou": scalar(miou(cm)),
        "iou": clean(iou(cm)),
        "precision": clean(precision(cm)),
        "recall": clean(recall(cm)),
        "f1": clean(f1(cm)),
        "confusion": cm.tolist(),
    }
    if void_class is not None:
        out["macc_no_void"] = scalar(macc(cm, include_void=False, void_class=void_class))
        out["miou_no_void"] = scalar(miou(cm, include_void=False, void_class=void_class))
        out["oacc_no_void"] = scalar(oacc_no_void(cm, void_class))
    return out


def error_mask(
    pred: np.ndarray, target: np.ndarray, *, ignore: int | None = IGNORE
) -> tuple[np.ndarray, np.ndarray]:
    """(errors, valid): bool maps, errors = pred != target (the paper's XOR map), valid = target
    labelled (``target != ignore``); errors is False outside valid."""
    if pred.shape != target.shape:
        raise LabelError(f"prediction shape {pred.shape} differs from target shape {target.shape}")
    valid = np.ones(target.shape, dtype=bool) if ignore is None else target != ignore
    return (pred != target) & valid, valid


@dataclass(frozen=True)
class PRCurve:
    """Precision-recall of an uncertainty map as an error detector, by decreasing threshold.

    thresholds: (J,) float64 distinct scores, decreasing; flagged pixels have score >= threshold.
    precision, recall: (J,) float64 at each threshold (recall increasing to 1).
    average_precision: sum_j (R_j - R_{j-1}) P_j with R_0 = 0 (AUPRC); NaN without any error.
    positives: number of error pixels counted.
    """

    thresholds: np.ndarray
    precision: np.ndarray
    recall: np.ndarray
    average_precision: float
    positives: int

    def points(self, max_points: int | None = 512) -> dict[str, list[float]]:
        """JSON-ready curve, thinned to about ``max_points`` evenly spaced entries for plotting
        (the first and last kept); ``average_precision`` is always the exact value."""
        idx = np.arange(self.thresholds.size)
        if max_points is not None and idx.size > max_points:
            idx = np.unique(np.linspace(0, idx.size - 1, max_points).round().astype(np.int64))
        return {
            "threshold": self.thresholds[idx].tolist(),
            "precision": self.precision[idx].tolist(),
            "recall": self.recall[idx].tolist(),
        }


def pr_curve(score: np.ndarray, errors: np.ndarray, *, mask: np.ndarray | None = None) -> PRCurve:
    """Precision-recall curve and average precision of ``score`` (higher = more uncertain)
    against ``errors`` (bool, True = wrongly labelled), over pixels where ``mask`` is True.

    score: float map, finite where counted; errors and mask: bool maps of the same shape.
    """
    if score.shape != errors.shape:
        raise LabelError(f"score shape {score.shape} differs from error mask shape {errors.shape}")
    keep = _counted(score.shape, mask)
    s = np.asarray(score[keep], dtype=np.float64)
    y = np.asarray(errors[keep], dtype=bool)
    if not np.isfinite(s).all():
        raise ValueError("uncertainty score holds NaN or infinite values at counted pixels")
    order = np.argsort(-s, kind="stable")
    s, y = s[order], y[order]
    # last index of each run of equal scores: the curve moves only between distinct thresholds
    last = np.flatnonzero(np.diff(s) != 0)
    last = np.append(last, s.size - 1) if s.size else last
    tps = np.cumsum(y, dtype=np.int64)[last]
    flagged = last + 1
    positives = int(tps[-1]) if tps.size else 0
    prec = tps / flagged
    if positives == 0:
        rec = np.full(tps.shape, np.nan)
        ap = math.nan
    else:
        rec = tps / positives
        ap = float(np.sum(np.diff(rec, prepend=0.0) * prec))
    return PRCurve(s[last], prec.astype(np.float64), rec, ap, positives)


def auprc(score: np.ndarray, errors: np.ndarray, *, mask: np.ndarray | None = None) -> float:
    """Area under the precision-recall curve (average precision); NaN when there is no error."""
    return pr_curve(score, errors, mask=mask).average_precision


def map_entropy(
    values: np.ndarray,
    *,
    bins: int,
    value_range: tuple[float, float] | None = None,
    mask: np.ndarray | None = None,
    base: float = math.e,
) -> float:
    """Shannon entropy -sum_k p_k log p_k of the histogram of a map's values in ``bins`` bins.

    values: any numeric map (an error map with ``bins=2, value_range=(0, 1)``, an uncertainty map);
    only finite values where ``mask`` is True count. value_range: histogram range, default the
    counted values' min and max. Returns 0 for a constant map, NaN when nothing is counted
    (values outside ``value_range`` are not counted).
    """
    if bins < 1:
        raise ValueError(f"bins must be >= 1, got {bins}")
    keep = _counted(values.shape, mask)
    v = np.asarray(values[keep], dtype=np.float64)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return math.nan
    counts, _ = np.histogram(v, bins=bins, range=value_range)
    if counts.sum() == 0:  # every value outside value_range
        return math.nan
    p = counts[counts > 0] / counts.sum()
    return float(-(p * np.log(p)).sum() / math.log(base))


@dataclass(frozen=True)
class Calibration:
    """Reliability diagram of confidence against correctness in equal-width bins of [0, 1].

    edges: (B+1,) bin edges; bin b holds confidences in (edges[b], edges[b+1]] (0 goes to bin 0).
    confidence, accuracy: (B,) mean confidence and fraction correct per bin, NaN where empty.
    count: (B,) int64 pixels per bin.
    ece: sum_b count_b / N |accuracy_b - confidence_b|; mce: the largest gap over non-empty bins.
    """

    edges: np.ndarray
    confidence: np.ndarray
    accuracy: np.ndarray
    count: np.ndarray
    ece: float
    mce: float

    def to_dict(self) -> dict[str, object]:
        def clean(a: np.ndarray) -> list[float | None]:
            return [None if math.isnan(x) else float(x) for x in a]

        return {
            "edges": self.edges.tolist(),
            "confidence": clean(self.confidence),
            "accuracy": clean(self.accuracy),
            "count": self.count.tolist(),
            "ece": self.ece,
            "mce": self.mce,
        }


def calibration(
    confidence: np.ndarray,
    correct: np.ndarray,
    *,
    bins: int = 15,
    mask: np.ndarray | None = None,
) -> Calibration:
    """Expected calibration error and reliability-diagram data.

    confidence: float map in [0, 1] (e.g. ``EnsembleStats.confidence``); correct: bool map,
    True where the pseudo-label equals the target; mask: bool, True = count (labelled, non-void).
    """
    if confidence.shape != correct.shape:
        raise LabelError(f"confidence shape {confidence.shape} differs from {correct.shape}")
    if bins < 1:
        raise ValueError(f"bins must be >= 1, got {bins}")
    keep = _counted(confidence.shape, mask)
    c = np.asarray(confidence[keep], dtype=np.float64)
    y = np.asarray(correct[keep], dtype=np.float64)
    if c.size and (not np.isfinite(c).all() or c.min() < 0 or c.max() > 1):
        raise ValueError("confidence must be finite and within [0, 1]")
    edges = np.linspace(0.0, 1.0, bins + 1)
    idx = np.searchsorted(edges[1:-1], c, side="left")  # right-closed bins, as sklearn
    count = np.bincount(idx, minlength=bins).astype(np.int64)
    conf = _ratio(np.bincount(idx, weights=c, minlength=bins), count)
    acc = _ratio(np.bincount(idx, weights=y, minlength=bins), count)
    gap = np.abs(acc - conf)
    filled = count > 0
    total = count.sum()
    ece = float((count[filled] * gap[filled]).sum() / total) if total else math.nan
    mce = float(gap[filled].max()) if total else math.nan
    return Calibration(edges, conf, acc, count, ece, mce)
