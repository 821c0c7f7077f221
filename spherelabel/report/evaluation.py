"""Scores of predictions (and refined masks) against the ground truth, pooled over scans.

Segmentation scores count every labelled pixel (255 ignored), Void included, as
``spherelabel evaluate`` does; mIoU and mAcc are also given without Void. The uncertainty maps
are scored as error detectors (precision–recall, AUPRC) and the confidence for calibration over
labelled pixels with a return whose truth is not Void.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .. import metrics
from .source import Prediction

UNCERTAINTY_MAPS = {"mutual information": "mutual_info", "entropy": "entropy"}


@dataclass
class Evaluation:
    """Accumulates scans; ``result`` gives the pooled scores."""

    num_classes: int
    void: int | None
    confusion: np.ndarray = field(init=False)
    scans: dict[str, dict[str, Any]] = field(default_factory=dict)
    _scores: dict[str, list[np.ndarray]] = field(default_factory=dict)
    _errors: list[np.ndarray] = field(default_factory=list)
    _confidence: list[np.ndarray] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.confusion = np.zeros((self.num_classes, self.num_classes), dtype=np.int64)

    def add(self, name: str, truth: np.ndarray, pred: np.ndarray) -> np.ndarray:
        """Count one scan's (H, W) uint8 prediction against its truth; returns the mask of the
        pixels scored for uncertainty (labelled, a return, truth not Void)."""
        cm = metrics.confusion_matrix(pred, truth, self.num_classes)
        self.confusion += cm
        self.scans[name] = metrics.summary(cm, void_class=self.void)
        keep = truth != metrics.IGNORE
        if self.void is not None:
            keep &= truth != self.void
        return keep

    def add_prediction(self, name: str, truth: np.ndarray, void: np.ndarray, p: Prediction) -> None:
        keep = self.add(name, truth, p.pseudo_label) & ~void
        errors = (p.pseudo_label != truth) & keep
        self._errors.append(errors[keep])
        for label, attr in UNCERTAINTY_MAPS.items():
            values = getattr(p, attr)
            if values is not None:
                self._scores.setdefault(label, []).append(values[keep].astype(np.float64))
                ap = metrics.auprc(values, errors, mask=keep) if errors.any() else math.nan
                self.scans[name][f"auprc_{attr}"] = None if math.isnan(ap) else ap
        if p.confidence is not None:
            self._confidence.append(np.clip(p.confidence[keep], 0.0, 1.0))

    def result(self, *, calibration_bins: int = 15) -> dict[str, Any]:
        out: dict[str, Any] = {"overall": metrics.summary(self.confusion, void_class=self.void)}
        out["scans"] = self.scans
        if not self._errors:
            return out
        errors = np.concatenate(self._errors)
        out["error_rate"] = float(errors.mean()) if errors.size else None
        curves = {}
        n = errors.size
        for label, parts in self._scores.items():
            values = np.concatenate(parts)
            if len(parts) != len(self._errors) or values.size != n or not errors.any():
                continue
            curves[label] = metrics.pr_curve(values, errors)
        out["pr"] = curves
        if self._confidence and sum(c.size for c in self._confidence) == n:
            conf = np.concatenate(self._confidence)
            out["calibration"] = metrics.calibration(conf, ~errors, bins=calibration_bins)
        return out


def confusion_normalised(cm: np.ndarray) -> np.ndarray:
    """Rows (true classes) as fractions; NaN rows for classes absent from the truth."""
    totals = cm.sum(axis=1, keepdims=True).astype(np.float64)
    out = np.full(cm.shape, np.nan)
    np.divide(cm, totals, out=out, where=totals > 0)
    return out
