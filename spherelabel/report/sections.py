"""The report page: section order, overview, dataset statistics, correlation, effort; the numbers
behind them go to report.json (label-quality sections in ``quality``)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from . import plots
from .dataset import binned, roughness_table
from .effort import EffortEvent, summarise
from .html import Page, figure, paragraph, table
from .quality import (
    calibration_section,
    refinement_section,
    segmentation_section,
    uncertainty_section,
)

if TYPE_CHECKING:
    from .build import Collected, ReportParams
    from .source import ReportSource

SECTIONS = (
    ("overview", "Overview"),
    ("dataset", "Dataset statistics"),
    ("correlation", "Feature correlation"),
    ("segmentation", "Segmentation quality"),
    ("uncertainty", "Uncertainty against errors"),
    ("calibration", "Calibration"),
    ("refinement", "3D refinement"),
    ("effort", "Annotation effort"),
)


def _share(counts: np.ndarray) -> list[float]:
    total = counts.sum()
    return [float(v / total) if total else 0.0 for v in counts]


def _overview(page: Page, c: Collected, source: ReportSource) -> dict[str, Any]:
    inputs = source.describe()
    rows = [
        [
            r["scan"],
            r["grid"],
            r["step_deg"],
            r["pixels_with_points"],
            r["labelled_pixels"],
            r["points"],
        ]
        for r in c.scans
    ]
    page.add(
        "overview",
        "Overview",
        paragraph("Inputs: " + "; ".join(f"{k} = {v}" for k, v in inputs.items())),
        paragraph(f"Class schema {c.schema.name}: {', '.join(c.schema.names)}."),
        table(
            ["scan", "grid", "step (°)", "pixels with points", "labelled pixels", "points"], rows
        ),
    )
    return {"scans": c.scans}


def _dataset(page: Page, c: Collected, p: ReportParams, img: Path) -> dict[str, Any]:
    names = [*c.schema.names, "unlabelled"]
    parts: list[str] = []
    out: dict[str, Any] = {}
    if c.pixel_counts is not None or c.point_counts is not None:
        px = c.pixel_counts if c.pixel_counts is not None else np.zeros(len(names), np.int64)
        pt = c.point_counts
        rows = []
        for i, name in enumerate(names):
            rows.append(
                [
                    name,
                    int(px[i]),
                    _share(px)[i],
                    None if pt is None else int(pt[i]),
                    None if pt is None else _share(pt)[i],
                ]
            )
        parts.append(table(["class", "pixels", "pixel share", "points", "point share"], rows))
        groups = {"pixels": [max(int(v), 0) for v in px]}
        if pt is not None:
            groups["points"] = [int(v) for v in pt]
        plots.bar_chart(
            img / "class_counts.png",
            names,
            groups,
            ylabel="count (log)",
            log=True,
            title="Class counts",
        )
        parts.append(figure("img/class_counts.png", "Class counts in pixels and points"))
        out["class_counts"] = {
            "classes": names,
            "pixels": px.tolist(),
            "points": None if pt is None else pt.tolist(),
        }
    if c.scans_without_points:
        parts.append(
            paragraph(
                "Points (class counts in points, roughness) unavailable for "
                f"{', '.join(c.scans_without_points)}: the scan file named in the manifest "
                "could not be read or has no labels.",
                note=True,
            )
        )
    if c.density:
        r = np.concatenate([d.range_m for d in c.density])
        h = np.concatenate([d.height_m for d in c.density])
        d = np.concatenate([x.density for x in c.density])
        by_range, by_height = binned(r, d, p.bins), binned(h, d, p.bins)
        panels = [
            {
                "x": b.centres,
                "median": b.median,
                "low": b.q25,
                "high": b.q75,
                "bars": b.count,
                "bars_label": "pixels",
                "xlabel": xlabel,
                "ylabel": "point density (points/m²)",
                "log": True,
            }
            for b, xlabel in ((by_range, "range (m)"), (by_height, "height above scanner (m)"))
        ]
        plots.binned(img / "density_range_height.png", panels, title="Point density")
        parts.append(
            figure(
                "img/density_range_height.png",
                "Point density (median, Q25–Q75) against range and height; grey "
                "bars: pixels per bin",
            )
        )
        out["density_by_range"] = by_range.to_dict()
        out["density_by_height"] = by_height.to_dict()
    for name, density, grid in c.density_maps:
        values = np.where(density > 0, density, np.nan).astype(np.float64)
        extent = (0.0, 360.0, grid.zenith_max_deg, grid.zenith_min_deg)
        fname = f"density_map_{_safe(name)}.png"
        plots.image(
            img / fname,
            values,
            title=f"Points per pixel: {name}",
            cmap="magma",
            log=True,
            label="points",
            extent=extent,
        )
        parts.append(figure(f"img/{fname}", f"Density map of {name} (white: no return)"))
    if c.roughness:
        rows_r = roughness_table(c.roughness, c.schema.names)
        parts.append(
            paragraph(
                f"Local roughness: sqrt(λ_min) of the local covariance, radius "
                f"{p.roughness.radius} m, nearest {p.roughness.max_neighbors} neighbours at most; "
                f"points with fewer than {p.roughness.min_neighbors} neighbours excluded."
            )
        )
        parts.append(
            table(
                [
                    "label",
                    "class",
                    "median (cm)",
                    "Q25 (cm)",
                    "Q75 (cm)",
                    "P95 (cm)",
                    "excluded (NaN)",
                    "points",
                ],
                [list(r.values()) for r in rows_r],
                digits=2,
            )
        )
        cats = [str(r["class"]) for r in rows_r]

        def column(key: str) -> list[float]:
            return [np.nan if r[key] is None else float(r[key]) for r in rows_r]

        med = column("median_cm")
        errs = {"median": (column("q25_cm"), column("q75_cm"))}
        plots.bar_chart(
            img / "roughness.png",
            cats,
            {"median": np.nan_to_num(med).tolist()},
            ylabel="roughness (cm)",
            title="Local roughness per class (Q25–Q75)",
            errors=errs,
        )
        parts.append(figure("img/roughness.png", "Local surface roughness per class"))
        out["roughness"] = rows_r
    page.add("dataset", "Dataset statistics", *parts)
    return out


def _safe(name: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in name)


def _correlation(page: Page, c: Collected, img: Path) -> dict[str, Any]:
    if not c.correlation:
        page.add(
            "correlation",
            "Feature correlation",
            paragraph(c.hints["correlation"], note=True),
        )
        return {}
    channels, mats = max(c.correlation.items(), key=lambda kv: len(kv[1]))
    mean = np.mean(np.stack(mats), axis=0)
    plots.heatmap(
        img / "correlation.png",
        mean,
        rows=channels,
        cols=channels,
        cmap="coolwarm",
        vmin=-1,
        vmax=1,
        title=f"Pearson correlation (mean of {len(mats)} scans)",
        fmt=".1f",
    )
    off = np.abs(mean[~np.eye(len(channels), dtype=bool)])
    page.add(
        "correlation",
        "Feature correlation",
        figure(
            "img/correlation.png",
            "Pearson correlation of the feature channels over "
            "pixels with a return (correlation.json of `spherelabel project`)",
        ),
        paragraph(
            f"Median |ρ| off the diagonal: {np.median(off):.2f}; "
            f"{np.mean(off <= 0.4):.0%} of the pairs have |ρ| ≤ 0.4."
        ),
    )
    return {"channels": list(channels), "matrix": mean.tolist(), "scans": len(mats)}


def _effort(page: Page, events: Sequence[EffortEvent], img: Path, hint: str) -> dict[str, Any]:
    if not events:
        page.add("effort", "Annotation effort", paragraph(hint, note=True))
        return {}
    per_scan, per_user = summarise(events, "scan"), summarise(events, "user")
    head = ["events", "pixels painted", "active time (min)", "pixels per active minute"]

    def rows(summary: list[dict[str, Any]], key: str) -> list[list[Any]]:
        return [
            [s[key], s["events"], s["pixels"], s["active_s"] / 60, s["pixels_per_min"]]
            for s in summary
        ]

    plots.bar_chart(
        img / "effort.png",
        [s["user"] for s in per_user],
        {"active minutes": [s["active_s"] / 60 for s in per_user]},
        ylabel="active minutes",
        title="Active annotation time per annotator",
    )
    total_px = sum(e.pixels for e in events)
    total_s = sum(e.seconds for e in events)
    page.add(
        "effort",
        "Annotation effort",
        paragraph(
            f"{len(events)} events: {total_px:,} pixels painted in "
            f"{total_s / 3600:.2f} h of active time."
        ),
        table(["scan", *head], rows(per_scan, "scan")),
        table(["annotator", *head], rows(per_user, "user")),
        figure("img/effort.png", "Active time per annotator"),
    )
    return {"per_scan": per_scan, "per_user": per_user, "pixels": total_px, "active_s": total_s}


def render_page(
    c: Collected,
    events: Sequence[EffortEvent],
    source: ReportSource,
    params: ReportParams,
    out: Path,
) -> tuple[Page, dict[str, Any]]:
    """The page and report.json's numbers; PNGs go to ``out/img``."""
    img = out / "img"
    page = Page(source.title, intro="Generated by `spherelabel report`.")
    numbers: dict[str, Any] = {"overview": _overview(page, c, source)}
    numbers["dataset"] = _dataset(page, c, params, img)
    numbers["correlation"] = _correlation(page, c, img)
    numbers["segmentation"], res = segmentation_section(page, c, img)
    if c.prediction is not None:
        numbers["uncertainty"] = uncertainty_section(page, res, img)
        numbers["calibration"] = calibration_section(page, res, img)
    else:
        for anchor, title in SECTIONS[4:6]:
            page.add(anchor, title, paragraph(c.hints["pred"], note=True))
    numbers["refinement"] = refinement_section(page, c, img)
    numbers["effort"] = _effort(page, events, img, c.hints["events"])
    return page, numbers
