"""Figures of the reports and benchmarks as PNG files (matplotlib, Agg backend, imported lazily).

Every function takes plain arrays or mappings, writes one PNG and returns its path, so the
callers (``spherelabel report``, ``simulate``, ``ablate``) stay free of plotting code and
``import spherelabel`` never loads matplotlib.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

DPI = 110


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    _pyplot().close(fig)
    return path


def line_chart(
    path: str | Path,
    series: Mapping[str, tuple[Sequence[float], Sequence[float | None]]],
    *,
    xlabel: str,
    ylabel: str,
    title: str = "",
    hlines: Mapping[str, float] | None = None,
    xlog: bool = False,
    markers: bool = True,
    integer_x: bool = False,
    xticklabels: Sequence[str] | None = None,
) -> Path:
    """One line per series ``name -> (xs, ys)`` (None ys are gaps); dashed horizontal
    reference lines ``label -> y``; ``xticklabels`` names the points 0, 1, 2, … of the x axis."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for name, (xs, ys) in series.items():
        y = np.array([np.nan if v is None else v for v in ys], dtype=np.float64)
        ax.plot(np.asarray(xs, dtype=np.float64), y, marker="o" if markers else None, label=name)
    for k, (label, value) in enumerate((hlines or {}).items()):
        ax.axhline(value, linestyle="--", color=f"C{7 + k % 3}", linewidth=1, label=label)
    if xlog:
        ax.set_xscale("log")
    if integer_x:
        from matplotlib.ticker import MaxNLocator

        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    if xticklabels is not None:
        ax.set_xticks(np.arange(len(xticklabels)), xticklabels, rotation=30, ha="right")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def bar_chart(
    path: str | Path,
    categories: Sequence[str],
    groups: Mapping[str, Sequence[float]],
    *,
    ylabel: str,
    title: str = "",
    log: bool = False,
    errors: Mapping[str, tuple[Sequence[float], Sequence[float]]] | None = None,
) -> Path:
    """Grouped bars: one bar per category and group; ``errors`` (group -> (low, high)) draws
    asymmetric error bars (e.g. an interquartile range around a median)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(max(5.0, 0.9 * len(categories) + 2), 4.2))
    n = max(len(groups), 1)
    width = 0.8 / n
    x = np.arange(len(categories))
    for k, (name, values) in enumerate(groups.items()):
        v = np.asarray(values, dtype=np.float64)
        yerr = None
        if errors and name in errors:
            low, high = (np.asarray(a, dtype=np.float64) for a in errors[name])
            yerr = np.vstack([np.clip(v - low, 0, None), np.clip(high - v, 0, None)])
        ax.bar(x + (k - (n - 1) / 2) * width, v, width, label=name, yerr=yerr, capsize=3)
    ax.set_xticks(x, categories, rotation=30, ha="right")
    ax.set_ylabel(ylabel)
    if log:
        ax.set_yscale("log")
    if title:
        ax.set_title(title)
    if len(groups) > 1:
        ax.legend(fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    return _save(fig, path)


def heatmap(
    path: str | Path,
    matrix: np.ndarray,
    *,
    rows: Sequence[str],
    cols: Sequence[str],
    title: str = "",
    cmap: str = "viridis",
    vmin: float | None = None,
    vmax: float | None = None,
    fmt: str = ".2f",
    xlabel: str = "",
    ylabel: str = "",
) -> Path:
    """An annotated matrix (rows × cols); NaN cells are blank."""
    plt = _pyplot()
    m = np.asarray(matrix, dtype=np.float64)
    fig, ax = plt.subplots(
        figsize=(max(4.5, 0.6 * len(cols) + 2.5), max(3.5, 0.45 * len(rows) + 2))
    )
    im = ax.imshow(np.ma.masked_invalid(m), cmap=cmap, vmin=vmin, vmax=vmax, aspect="auto")
    fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04)
    ax.set_xticks(np.arange(len(cols)), cols, rotation=45, ha="right", fontsize=8)
    ax.set_yticks(np.arange(len(rows)), rows, fontsize=8)
    if m.size <= 400:
        for (i, j), v in np.ndenumerate(m):
            if np.isfinite(v):
                r, g, b, _ = im.cmap(im.norm(v))  # text contrasts with its cell, whatever the map
                colour = "black" if 0.299 * r + 0.587 * g + 0.114 * b > 0.5 else "white"
                ax.text(j, i, format(v, fmt), ha="center", va="center", fontsize=7, color=colour)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title)
    return _save(fig, path)


def pr_curves(
    path: str | Path, curves: Mapping[str, tuple[np.ndarray, np.ndarray, float]], *, base: float
) -> Path:
    """Precision–recall curves ``name -> (recall, precision, AUPRC)`` with the chance level
    ``base`` (the error rate)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5.2, 4.4))
    for name, (rec, prec, ap) in curves.items():
        ax.step(rec, prec, where="post", label=f"{name} (AUPRC {ap:.3f})")
    ax.axhline(base, linestyle="--", color="grey", linewidth=1, label=f"chance ({base:.3f})")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1.02)
    ax.set_xlabel("recall (errors found)")
    ax.set_ylabel("precision (flagged pixels that are errors)")
    ax.set_title("Uncertainty as an error detector")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def reliability(
    path: str | Path,
    confidence: np.ndarray,
    accuracy: np.ndarray,
    count: np.ndarray,
    *,
    ece: float,
) -> Path:
    """Reliability diagram: accuracy against mean confidence per bin, bin sizes below."""
    plt = _pyplot()
    fig, (ax, hist) = plt.subplots(
        2, 1, figsize=(5.2, 5.6), gridspec_kw={"height_ratios": [3, 1]}, sharex=True
    )
    ok = np.isfinite(confidence) & np.isfinite(accuracy)
    ax.plot([0, 1], [0, 1], linestyle="--", color="grey", linewidth=1, label="perfect")
    ax.plot(confidence[ok], accuracy[ok], marker="o", label=f"ensemble (ECE {ece:.3f})")
    ax.set_ylabel("accuracy")
    ax.set_ylim(0, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("Calibration of the ensemble confidence")
    edges = np.linspace(0, 1, len(count) + 1)
    hist.bar(edges[:-1], count, width=np.diff(edges), align="edge", color="C0", alpha=0.6)
    hist.set_yscale("log")
    hist.set_xlabel("confidence")
    hist.set_ylabel("pixels")
    return _save(fig, path)


def image(
    path: str | Path,
    values: np.ndarray,
    *,
    title: str,
    cmap: str = "viridis",
    log: bool = False,
    label: str = "",
    extent: tuple[float, float, float, float] | None = None,
) -> Path:
    """An (H, W) map with a colour bar; NaN pixels are blank. ``extent`` in degrees
    (azimuth left, right, zenith bottom, top)."""
    plt = _pyplot()
    from matplotlib.colors import LogNorm

    v = np.asarray(values, dtype=np.float64)
    h, w = v.shape
    fig, ax = plt.subplots(figsize=(min(12.0, 3 + 8 * w / max(h, 1) / 2.7), 3.8))
    finite = v[np.isfinite(v) & (v > 0)] if log else v[np.isfinite(v)]
    norm = LogNorm(vmin=finite.min(), vmax=finite.max()) if log and finite.size else None
    im = ax.imshow(np.ma.masked_invalid(v), cmap=cmap, norm=norm, extent=extent, aspect="auto")
    fig.colorbar(im, ax=ax, fraction=0.03, pad=0.02, label=label)
    if extent is not None:
        ax.set_xlabel("azimuth (°)")
        ax.set_ylabel("zenith (°)")
    ax.set_title(title)
    return _save(fig, path)


def binned(
    path: str | Path,
    panels: Sequence[dict[str, Any]],
    *,
    title: str = "",
) -> Path:
    """Side-by-side panels of binned statistics. Each panel: ``x`` (bin centres), ``median``,
    optional ``low``/``high`` (a band), optional ``bars`` (drawn on a second axis), ``xlabel``,
    ``ylabel``, ``bars_label``, ``log`` (y axis)."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(panels), figsize=(5.2 * len(panels), 4.0), squeeze=False)
    for ax, p in zip(axes[0], panels, strict=True):
        x = np.asarray(p["x"], dtype=np.float64)
        if "bars" in p:
            twin = ax.twinx()
            width = float(np.median(np.diff(x))) if x.size > 1 else 1.0
            twin.bar(x, p["bars"], width=width * 0.9, color="grey", alpha=0.25)
            twin.set_ylabel(p.get("bars_label", "count"))
        if "median" in p:
            ax.plot(x, p["median"], marker="o", color="C0", label="median")
            if "low" in p and "high" in p:
                ax.fill_between(x, p["low"], p["high"], color="C0", alpha=0.2, label="Q25–Q75")
            ax.legend(fontsize=8)
        if p.get("log"):
            ax.set_yscale("log")
        ax.set_xlabel(p["xlabel"])
        ax.set_ylabel(p["ylabel"])
        ax.grid(alpha=0.3)
        ax.set_zorder(1)
        ax.patch.set_visible(False)
    if title:
        fig.suptitle(title)
    return _save(fig, path)
