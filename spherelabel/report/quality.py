"""The report's sections on label quality: segmentation, uncertainty, calibration, refinement."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from . import plots
from .evaluation import confusion_normalised
from .html import Page, figure, paragraph, table

if TYPE_CHECKING:
    from .build import Collected


def segmentation_section(
    page: Page, c: Collected, img: Path
) -> tuple[dict[str, Any], dict[str, Any]]:
    ev = c.prediction
    if ev is None:
        page.add(
            "segmentation",
            "Segmentation quality",
            paragraph(c.hints["pred"], note=True),
        )
        return {}, {}
    res = ev.result(calibration_bins=15)
    overall = res["overall"]
    names = c.schema.names
    rows = [
        [n, overall["iou"][i], overall["precision"][i], overall["recall"][i]]
        for i, n in enumerate(names)
    ]
    scan_rows = [
        [n, s["oacc"], s["macc"], s["miou"], s["miou_no_void"], s.get("auprc_mutual_info")]
        for n, s in res["scans"].items()
    ]
    scan_rows.append(
        ["all", overall["oacc"], overall["macc"], overall["miou"], overall["miou_no_void"], None]
    )
    plots.heatmap(
        img / "confusion.png",
        confusion_normalised(ev.confusion),
        rows=names,
        cols=names,
        vmin=0,
        vmax=1,
        cmap="Blues",
        ylabel="truth",
        xlabel="prediction",
        title="Confusion matrix (rows sum to 1)",
    )
    page.add(
        "segmentation",
        "Segmentation quality",
        table(
            ["scan", "oAcc", "mAcc", "mIoU", "mIoU (no Void)", "AUPRC MI"],
            scan_rows,
            ranked={3: True, 4: True},
        ),
        table(["class", "IoU", "precision", "recall"], rows, ranked={1: True}),
        figure("img/confusion.png", "Confusion matrix of the ensemble's pseudo-labels"),
    )
    return {"overall": overall, "scans": res["scans"]}, res


def uncertainty_section(page: Page, res: dict[str, Any], img: Path) -> dict[str, Any]:
    curves = res.get("pr") or {}
    if not curves:
        page.add(
            "uncertainty",
            "Uncertainty against errors",
            paragraph("No uncertainty maps (mi.npy, entropy.npy) with errors to score.", note=True),
        )
        return {}
    base = float(res.get("error_rate") or 0.0)
    plots.pr_curves(
        img / "pr_curve.png",
        {k: (v.recall, v.precision, v.average_precision) for k, v in curves.items()},
        base=base,
    )
    page.add(
        "uncertainty",
        "Uncertainty against errors",
        paragraph(
            f"Error rate over labelled pixels with a return: {base:.3f} (the AUPRC of "
            "a map that knows nothing)."
        ),
        table(
            ["map", "AUPRC", "errors"],
            [[k, v.average_precision, v.positives] for k, v in curves.items()],
        ),
        figure(
            "img/pr_curve.png",
            "Precision–recall of each uncertainty map as a detector of the ensemble's errors",
        ),
    )
    return {
        k: {"auprc": v.average_precision, "errors": v.positives, **v.points(256)}
        for k, v in curves.items()
    }


def calibration_section(page: Page, res: dict[str, Any], img: Path) -> dict[str, Any]:
    cal = res.get("calibration")
    if cal is None:
        page.add(
            "calibration",
            "Calibration",
            paragraph("No confidence maps (confidence.npy) in the predictions.", note=True),
        )
        return {}
    plots.reliability(img / "calibration.png", cal.confidence, cal.accuracy, cal.count, ece=cal.ece)
    page.add(
        "calibration",
        "Calibration",
        paragraph(f"Expected calibration error {cal.ece:.4f}, largest bin gap {cal.mce:.4f}."),
        figure("img/calibration.png", "Reliability diagram: accuracy against confidence"),
    )
    return cal.to_dict()


def refinement_section(page: Page, c: Collected, img: Path) -> dict[str, Any]:
    if not c.refined_scans:
        page.add(
            "refinement",
            "3D refinement",
            paragraph(c.hints["refined"], note=True),
        )
        return {}
    names = [
        n
        for n in [*c.schema.names, "unlabelled"]
        if c.histogram_before.get(n) or c.histogram_after.get(n)
    ]
    before = [c.histogram_before.get(n, 0) for n in names]
    after = [c.histogram_after.get(n, 0) for n in names]
    rows = [[n, b, a, a - b] for n, b, a in zip(names, before, after, strict=True)]
    plots.bar_chart(
        img / "refinement_histogram.png",
        names,
        {"before refinement": before, "after refinement": after},
        ylabel="points",
        title="Class histogram before and after 3D refinement",
    )
    parts = [
        table(["class", "points before", "points after", "change"], rows),
        figure(
            "img/refinement_histogram.png",
            "Points per class before (back-projected) "
            "and after (kNN vote, Random Forest) refinement",
        ),
    ]
    out: dict[str, Any] = {
        "histogram_before": c.histogram_before,
        "histogram_after": c.histogram_after,
        "scans": c.refined_scans,
    }
    if c.refined is not None:
        after_s = c.refined.result()["overall"]
        row = [["refined masks", after_s["oacc"], after_s["miou"], after_s["miou_no_void"]]]
        if c.refined_prediction is not None:
            before_s = c.refined_prediction.result()["overall"]
            row.insert(
                0,
                [
                    "pseudo-labels (before)",
                    before_s["oacc"],
                    before_s["miou"],
                    before_s["miou_no_void"],
                ],
            )
            out["scores_before"] = before_s
        parts.append(
            table(["2D mask against the ground truth", "oAcc", "mIoU", "mIoU (no Void)"], row)
        )
        out["scores_after"] = after_s
    page.add("refinement", "3D refinement", *parts)
    return out
