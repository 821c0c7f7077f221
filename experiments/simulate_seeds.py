"""``simulate`` over several seeds: mean and spread, and a verdict that knows about noise.

Each seed draws other synthetic scans (or the same ``--data`` scans with other seed labels),
initialisations and random blocks; ``run_seeds`` runs ``experiments.simulate.run_simulation``
once per seed and ``aggregate`` summarises:

- per strategy and round: mean pixels and mean ± standard deviation (over seeds) of the test mIoU
  without Void, oAcc without Void, the AUPRC of MI and entropy beside the error rate (the AUPRC a
  chance detector scores), and ECE;
- per strategy: the mean gain over random at equal pixels (each seed's mean over rounds, then the
  mean and standard deviation over seeds) and the verdict: ``better`` when the mean gain exceeds
  its spread (the standard deviation over seeds), ``worse`` when it is below minus the spread,
  else ``tie``; with one seed there is no spread and the verdict says so;
- the pixels each strategy needs to reach ``target`` of the fully labelled mIoU (per seed, median),
  and the fully labelled reference (mean, spread, per-class IoU with each class's pixel share).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .bench.report import markdown_table
from .experiment import LogFn, quiet
from .simulate import SimulateParams, run_simulation


def run_seeds(
    params: SimulateParams,
    seeds: Sequence[int],
    *,
    out: Path | None = None,
    log: LogFn = quiet,
    **kwargs: Any,
) -> dict[str, Any]:
    """One ``run_simulation`` per seed (its outputs in ``out/seed<N>`` when given); aggregated."""
    from .simulation_report import write_outputs

    runs = []
    for seed in seeds:
        log(f"seed {seed}")
        result = run_simulation(params.model_copy(update={"seed": int(seed)}), log=log, **kwargs)
        if out is not None:
            write_outputs(result, out / f"seed{seed}")
        runs.append(result)
    return aggregate(runs)


def _stat(values: Sequence[float | None]) -> dict[str, float | None]:
    v = np.array([x for x in values if x is not None], dtype=np.float64)
    if v.size == 0:
        return {"mean": None, "std": None, "n": 0}
    return {
        "mean": float(v.mean()),
        "std": float(v.std(ddof=1)) if v.size > 1 else None,
        "n": int(v.size),
    }


_ROUND_KEYS = (
    "miou_no_void",
    "oacc_no_void",
    "auprc_mi",
    "auprc_entropy",
    "error_rate",
    "ece",
    "top20_classes",
)


def verdict_word(mean: float | None, spread: float | None) -> str:
    """``better``/``worse`` only when the mean gain is outside its spread, else ``tie``."""
    if mean is None:
        return "not compared"
    if spread is None:
        return "one seed: no spread"
    if mean > spread:
        return "better"
    if mean < -spread:
        return "worse"
    return "tie"


def aggregate(runs: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Mean and spread over the per-seed results of ``run_simulation`` (module docstring)."""
    first = runs[0]
    names = list(first["strategies"])
    strategies: dict[str, Any] = {}
    for name in names:
        curves = [r["strategies"][name]["curve"] for r in runs]
        rounds = min(len(c) for c in curves)
        per_round = []
        for i in range(rounds):
            row: dict[str, Any] = {
                "round": i,
                "pixels": float(np.mean([c[i]["pixels"] for c in curves])),
            }
            for key in _ROUND_KEYS:
                row[key] = _stat([c[i].get(key) for c in curves])
            per_round.append(row)
        gains = [
            r["comparison"].get(f"{name}_vs_random", {}).get("mean_gain_equal_pixels") for r in runs
        ]
        need = [r["strategies"][name]["pixels_to_target"] for r in runs]
        need_share = [
            None if n is None else n / r["pool_pixels"] for n, r in zip(need, runs, strict=True)
        ]
        gain = _stat(gains) if name != "random" else {"mean": None, "std": None, "n": 0}
        reached = [n for n in need_share if n is not None]
        strategies[name] = {
            "curve": per_round,
            "final_miou": _stat([c[-1]["miou_no_void"] for c in curves]),
            "gain_vs_random": gain,
            "gains_per_seed": gains,
            "verdict": "–" if name == "random" else verdict_word(gain["mean"], gain["std"]),
            "pixels_to_target": need,
            "share_to_target": need_share,
            "median_share_to_target": (
                float(np.median(reached)) if len(reached) * 2 > len(runs) else None
            ),
            "seeds_reaching_target": len(reached),
        }
    k = len(first["classes"])
    ref_iou = np.array(
        [[np.nan if v is None else v for v in r["reference"]["iou"]] for r in runs], dtype=float
    )
    share = np.mean([r.get("class_share", [np.nan] * k) for r in runs], axis=0)
    return {
        "seeds": [r["params"]["seed"] for r in runs],
        "preset": first["params"]["preset"],
        "params": first["params"],
        "classes": first["classes"],
        "pool_pixels": float(np.mean([r["pool_pixels"] for r in runs])),
        "reference": {
            "miou_no_void": _stat([r["reference"]["miou_no_void"] for r in runs]),
            "oacc_no_void": _stat([r["reference"].get("oacc_no_void") for r in runs]),
            "iou": [None if np.isnan(v) else float(v) for v in np.nanmean(ref_iou, axis=0)],
            "class_share": [None if np.isnan(v) else float(v) for v in share],
        },
        "strategies": strategies,
        "grid": first["grid"],
        "seconds": float(sum(r["seconds"] for r in runs)),
        "seconds_per_seed": [r["seconds"] for r in runs],
    }


def _pm(s: dict[str, Any], digits: int = 3) -> str:
    if s["mean"] is None:
        return "–"
    if s["std"] is None:
        return f"{s['mean']:.{digits}f}"
    return f"{s['mean']:.{digits}f} ± {s['std']:.{digits}f}"


def _share(v: float | None) -> str:
    return "not reached" if v is None else f"{100 * v:.1f} %"


def summary_table(agg: dict[str, Any]) -> str:
    ref = agg["reference"]
    rows = []
    for name, s in agg["strategies"].items():
        g = s["gain_vs_random"]
        rows.append(
            [
                name,
                _pm(s["final_miou"]),
                "–" if g["mean"] is None else _pm(g, 4).replace(" ±", " ±", 1),
                s["verdict"],
                _share(s["median_share_to_target"]),
                f"{s['seeds_reaching_target']} of {len(agg['seeds'])}",
                " / ".join(_share(v) for v in s["share_to_target"]),
            ]
        )
    rows.append(["full labels (reference)", _pm(ref["miou_no_void"]), "–", "–", "100 %", "–", "–"])
    head = [
        "strategy",
        "final mIoU (no Void), mean ± sd",
        "gain vs random at equal pixels, mean ± sd",
        "verdict",
        f"median pool share to {100 * agg['params']['target']:.0f} % of full",
        "seeds reaching it",
        "per seed",
    ]
    return markdown_table(head, rows)


def round_table(agg: dict[str, Any]) -> str:
    rows = []
    for name, s in agg["strategies"].items():
        for p in s["curve"]:
            rows.append(
                [
                    name,
                    p["round"],
                    round(p["pixels"]),
                    f"{100 * p['pixels'] / agg['pool_pixels']:.1f} %",
                    _pm(p["miou_no_void"]),
                    _pm(p["oacc_no_void"]),
                    _pm(p["auprc_mi"]),
                    _pm(p["auprc_entropy"]),
                    _pm(p["error_rate"]),
                    _pm(p["ece"]),
                ]
            )
    head = [
        "strategy",
        "round",
        "pixels (mean)",
        "of pool",
        "mIoU (no Void)",
        "oAcc (no Void)",
        "AUPRC MI",
        "AUPRC entropy",
        "error rate (AUPRC by chance)",
        "ECE",
    ]
    return markdown_table(head, rows)


def class_table(agg: dict[str, Any]) -> str:
    ref = agg["reference"]
    rows = [
        [c, "–" if sh is None else f"{100 * sh:.2f} %", "–" if v is None else f"{v:.3f}"]
        for c, sh, v in zip(agg["classes"], ref["class_share"], ref["iou"], strict=True)
    ]
    return markdown_table(["class", "test pixels (with a return)", "IoU, reference"], rows)


def write_seeds(agg: dict[str, Any], out: Path) -> dict[str, Path]:
    """``simulate_<preset>_seeds.json``, ``.md`` and ``.png`` (mean curves with ± sd bands)."""
    out.mkdir(parents=True, exist_ok=True)
    stem = f"simulate_{agg['preset']}_seeds"
    paths = {kind: out / f"{stem}.{kind}" for kind in ("json", "md", "png")}
    paths["json"].write_text(json.dumps(agg, indent=1, default=float))
    paths["md"].write_text(
        f"{summary_table(agg)}\n\nPer round (mean ± sd over seeds {agg['seeds']}):\n\n"
        f"{round_table(agg)}\n\nFully labelled reference per class:\n\n{class_table(agg)}\n"
    )
    plot_curves(agg, paths["png"])
    return paths


def plot_curves(agg: dict[str, Any], path: Path) -> Path:
    """Mean test mIoU against mean pixels per strategy, ± sd bands, reference and target lines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for i, (name, s) in enumerate(agg["strategies"].items()):
        xs = np.array([p["pixels"] for p in s["curve"]])
        m = np.array(
            [
                np.nan if p["miou_no_void"]["mean"] is None else p["miou_no_void"]["mean"]
                for p in s["curve"]
            ]
        )
        sd = np.array([p["miou_no_void"]["std"] or 0.0 for p in s["curve"]])
        ax.plot(xs, m, marker="o", color=f"C{i}", label=name)
        ax.fill_between(xs, m - sd, m + sd, color=f"C{i}", alpha=0.15)
    ref = agg["reference"]["miou_no_void"]["mean"]
    if ref is not None:
        ax.axhline(ref, linestyle="--", color="C7", linewidth=1, label="fully labelled")
        ax.axhline(
            agg["params"]["target"] * ref,
            linestyle=":",
            color="C8",
            linewidth=1,
            label=f"{100 * agg['params']['target']:.0f} % of full",
        )
    ax.set_xlabel("pixels annotated (whole pool)")
    ax.set_ylabel("test mIoU (no Void)")
    ax.set_title(f"{agg['preset']}: mean over seeds {agg['seeds']} (band: ± sd)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
