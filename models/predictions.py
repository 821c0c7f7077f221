"""Prediction folders (``spherelabel predict``) and their evaluation (``spherelabel evaluate``).

One folder per scan:

    pseudo_label.png      (H, W) uint8 ensemble label (class ids; Void where no return)
    confidence.npy        (H, W) float32 max ensemble probability
    entropy.npy           (H, W) float32 predictive (total) entropy, nats
    expected_entropy.npy  (H, W) float32 mean member entropy (aleatoric), nats
    mi.npy                (H, W) float32 mutual information (epistemic), nats
    member_labels.npy     (M, H, W) uint8 each member's label
    prediction.json       members, combination, class schema, scan
    previews/             pseudo_label.png, mi.png, entropy.png, confidence.png, member_<name>.png

Every file is written atomically; ``prediction.json`` last, so a folder with it is complete.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from spherelabel import metrics
from spherelabel.errors import ConfigError, LabelError
from spherelabel.io.atomic import atomic_output
from spherelabel.render import read_png, render_labels, render_map, render_uncertainty, write_png
from spherelabel.schemas import ClassSchema
from spherelabel.uncertainty import EnsembleStats

from .dataset import LABELS_PNG, PSEUDO_PNG, find_mask

PREDICTION_JSON = "prediction.json"
UNCERTAINTY_FILES = {"mi": "mi.npy", "entropy": "entropy.npy"}


def _save_npy(path: Path, array: np.ndarray) -> None:
    with atomic_output(path) as fh:
        np.save(fh, array, allow_pickle=False)


def save_prediction(
    folder: str | Path,
    stats: EnsembleStats,
    *,
    schema: ClassSchema,
    members: list[str],
    scan: str,
    previews: bool = True,
) -> Path:
    """Write one scan's ensemble outputs into ``folder`` (created if needed)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / PREDICTION_JSON).unlink(missing_ok=True)
    write_png(folder / PSEUDO_PNG, stats.pseudo_label)
    arrays = {
        "confidence.npy": stats.confidence,
        "entropy.npy": stats.entropy,
        "expected_entropy.npy": stats.expected_entropy,
        "mi.npy": stats.mutual_info,
        "member_labels.npy": stats.member_labels,
    }
    for name, array in arrays.items():
        _save_npy(folder / name, array)
    if previews:
        _previews(folder / "previews", stats, schema, members)
    info = {
        "format": "spherelabel.prediction/1",
        "scan": scan,
        "members": members,
        "combine": stats.combine,
        "class_schema": schema.model_dump(),
        "shape": list(stats.pseudo_label.shape),
    }
    with atomic_output(folder / PREDICTION_JSON) as fh:
        fh.write(json.dumps(info, indent=1).encode("utf-8"))
    return folder


def _previews(folder: Path, stats: EnsembleStats, schema: ClassSchema, members: list[str]) -> None:
    valid = ~stats.void
    palette = schema.palette()
    write_png(folder / "pseudo_label.png", render_labels(stats.pseudo_label, palette))
    write_png(folder / "mi.png", render_uncertainty(stats.mutual_info, valid))
    write_png(folder / "entropy.png", render_uncertainty(stats.entropy, valid))
    write_png(folder / "confidence.png", render_map(stats.confidence, valid, vmin=0.0, vmax=1.0))
    for name, labels in zip(members, stats.member_labels, strict=True):
        write_png(folder / f"member_{name}.png", render_labels(labels, palette))


@dataclass
class Prediction:
    """A prediction folder read back: labels (H, W) uint8 and uncertainty maps (H, W) float32."""

    scan: str
    pseudo_label: np.ndarray
    uncertainty: dict[str, np.ndarray]
    info: dict[str, Any]

    @property
    def schema(self) -> ClassSchema:
        return ClassSchema.model_validate(self.info["class_schema"])


def prediction_folders(pred_dir: str | Path) -> list[Path]:
    root = Path(pred_dir)
    if (root / PREDICTION_JSON).is_file():
        return [root]
    found = sorted(p.parent for p in root.glob(f"*/{PREDICTION_JSON}")) if root.is_dir() else []
    if not found:
        raise ConfigError(
            "no prediction folder (with prediction.json) found",
            path=root,
            hint="create them with `spherelabel predict`",
        )
    return found


def load_prediction(folder: str | Path) -> Prediction:
    folder = Path(folder)
    try:
        info = json.loads((folder / PREDICTION_JSON).read_text(encoding="utf-8"))
        labels = read_png(folder / PSEUDO_PNG)
        maps = {k: np.load(folder / f, allow_pickle=False) for k, f in UNCERTAINTY_FILES.items()}
    except (OSError, ValueError) as exc:
        raise ConfigError(f"incomplete prediction folder: {exc}", path=folder) from exc
    return Prediction(str(info.get("scan", folder.name)), labels, maps, info)


def evaluate_predictions(
    pred_dir: str | Path, truth_dir: str | Path, *, schema: ClassSchema | None = None
) -> dict[str, Any]:
    """Scores of prediction folders against ground-truth masks, per scan and pooled.

    Truth for scan ``s`` is ``truth_dir/s/labels.png`` (a projected folder) or ``truth_dir/s.png``.
    Segmentation scores count every labelled pixel (255 ignored), Void included, and report mIoU
    and mAcc with and without Void. AUPRC measures how well each uncertainty map finds the
    errors, over labelled pixels with a return.
    """
    truth_root = Path(truth_dir)
    preds = [load_prediction(f) for f in prediction_folders(pred_dir)]
    schema = schema or preds[0].schema
    void = schema.void
    k = schema.num_classes
    total = np.zeros((k, k), dtype=np.int64)
    pooled: dict[str, list[np.ndarray]] = {name: [] for name in UNCERTAINTY_FILES}
    pooled_errors: list[np.ndarray] = []
    scans: dict[str, Any] = {}
    for pred in preds:
        path = find_mask(pred.scan, truth_root)
        if path is None:
            raise LabelError(
                f"no ground truth for scan {pred.scan}",
                path=truth_root,
                hint=f"expected {pred.scan}/{LABELS_PNG} or {pred.scan}.png",
            )
        truth = read_png(path)
        if truth.shape != pred.pseudo_label.shape:
            raise LabelError(
                f"truth is {truth.shape}, prediction {pred.pseudo_label.shape}", path=path
            )
        cm = metrics.confusion_matrix(pred.pseudo_label, truth, k)
        total += cm
        errors, valid = metrics.error_mask(pred.pseudo_label, truth)
        keep = valid if void is None else valid & (truth != void)
        scores = metrics.summary(cm, void_class=void)
        for name, values in pred.uncertainty.items():
            scores[f"auprc_{name}"] = _clean(metrics.auprc(values, errors, mask=keep))
            pooled[name].append(values[keep])
        pooled_errors.append(errors[keep])
        scores["error_rate"] = float(errors[keep].mean()) if keep.any() else None
        scans[pred.scan] = scores
    overall = metrics.summary(total, void_class=void)
    errors_all = np.concatenate(pooled_errors)
    for name, parts in pooled.items():
        overall[f"auprc_{name}"] = _clean(metrics.auprc(np.concatenate(parts), errors_all))
    overall["error_rate"] = float(errors_all.mean()) if errors_all.size else None
    return {"classes": schema.names, "void_class": void, "overall": overall, "scans": scans}


def _clean(value: float) -> float | None:
    return None if np.isnan(value) else float(value)


def report_table(report: dict[str, Any]) -> str:
    """Markdown tables: one row per scan plus the pooled row, then per-class IoU."""
    from spherelabel.report.tables import markdown_table

    def fmt(v: Any) -> Any:
        return "–" if v is None else v

    keys = [
        "oacc",
        "oacc_no_void",
        "macc",
        "macc_no_void",
        "miou",
        "miou_no_void",
        "auprc_mi",
        "auprc_entropy",
        "error_rate",
    ]
    rows = [[name, *(fmt(s.get(k)) for k in keys)] for name, s in report["scans"].items()]
    rows.append(["all", *(fmt(report["overall"].get(k)) for k in keys)])
    head = [
        "scan",
        "oAcc",
        "oAcc (no Void)",
        "mAcc",
        "mAcc (no Void)",
        "mIoU",
        "mIoU (no Void)",
        "AUPRC MI",
        "AUPRC entropy",
        "error rate (AUPRC by chance)",
    ]
    iou = report["overall"]["iou"]
    classes = markdown_table(
        ["class", "IoU"], [[c, fmt(v)] for c, v in zip(report["classes"], iou, strict=True)]
    )
    return markdown_table(head, rows) + "\n\n" + classes
