"""Tables and figures of a simulated-annotator run (``experiments.simulate`` results).

Files: ``simulate.json`` (everything), ``simulate.md`` (the tables), ``simulate.png`` (mIoU against
pixels annotated, one line per strategy, with the fully labelled reference and its 95 % line),
``data_efficiency.png`` and ``data_efficiency.md`` (scores against the number of fully labelled
scans, the paper's data-efficiency curve).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from .bench.report import markdown_table


def _v(value: Any) -> Any:
    return "–" if value is None else value


def curve_table(results: dict[str, Any]) -> str:
    pool = results["pool_pixels"]
    rows = []
    for name, res in results["strategies"].items():
        for p in res["curve"]:
            rows.append(
                [
                    name,
                    p["round"],
                    p["pixels"],
                    f"{100 * p['pixels'] / pool:.1f} %",
                    p["corrected"],
                    _v(p["miou_no_void"]),
                    _v(p["miou"]),
                    _v(p["oacc"]),
                    _v(p["auprc_mi"]),
                ]
            )
    head = [
        "strategy",
        "round",
        "pixels annotated",
        "of pool",
        "pixels corrected",
        "mIoU (no Void)",
        "mIoU",
        "oAcc",
        "AUPRC MI",
    ]
    return markdown_table(head, rows)


def summary_table(results: dict[str, Any]) -> str:
    pool = results["pool_pixels"]
    ref = results["reference"]
    rows = []
    for name, res in results["strategies"].items():
        last = res["curve"][-1]
        need = res["pixels_to_target"]
        gain = results["comparison"].get(f"{name}_vs_random", {}).get("mean_gain_equal_pixels")
        rows.append(
            [
                name,
                last["pixels"],
                _v(last["miou_no_void"]),
                "not reached" if need is None else round(need),
                "–" if need is None else f"{100 * need / pool:.1f} %",
                "–" if gain is None else f"{gain:+.4f}",
            ]
        )
    rows.append(["full labels (reference)", pool, _v(ref["miou_no_void"]), "–", "100 %", "–"])
    head = [
        "strategy",
        "pixels annotated",
        "final mIoU (no Void)",
        f"pixels to {100 * results['params']['target']:.0f} % of full mIoU",
        "of pool",
        "mIoU gain vs random at equal pixels",
    ]
    return markdown_table(head, rows)


def efficiency_table(results: dict[str, Any]) -> str:
    rows = [
        [
            e["scans"],
            e["pixels"],
            _v(e["miou_no_void"]),
            _v(e["miou"]),
            _v(e["oacc"]),
            _v(e["macc"]),
            _v(e["auprc_mi"]),
            _v(e["mean_mi"]),
            e["train_s"],
        ]
        for e in results["efficiency"]
    ]
    head = [
        "labelled scans",
        "pixels",
        "mIoU (no Void)",
        "mIoU",
        "oAcc",
        "mAcc",
        "AUPRC MI",
        "mean MI (nats)",
        "train (s)",
    ]
    return markdown_table(head, rows)


def verdict(results: dict[str, Any]) -> str:
    """One sentence per strategy: does it beat random correction at equal pixels (one seed)?"""
    lines = []
    for name in results["strategies"]:
        cmp = results["comparison"].get(f"{name}_vs_random")
        if not cmp or cmp["mean_gain_equal_pixels"] is None:
            continue
        gain = cmp["mean_gain_equal_pixels"]
        word = "beats" if gain > 0 else "does not beat"
        lines.append(
            f"`{name}` {word} random correction at equal pixels in this run: mean mIoU "
            f"difference {gain:+.4f} over {cmp['rounds']} rounds, better in "
            f"{cmp['rounds_better']} of {cmp['rounds']} (one seed: run `--seeds` for the spread)."
        )
    return " ".join(lines) or "Random and another strategy were not both run: no comparison."


def write_outputs(results: dict[str, Any], out: Path) -> dict[str, Path]:
    from spherelabel.report import plots

    out.mkdir(parents=True, exist_ok=True)
    paths = {
        "json": out / "simulate.json",
        "md": out / "simulate.md",
        "png": out / "simulate.png",
        "efficiency_png": out / "data_efficiency.png",
        "efficiency_md": out / "data_efficiency.md",
    }
    paths["json"].write_text(json.dumps(results, indent=1, default=float))
    text = (
        f"{verdict(results)}\n\n{summary_table(results)}\n\nPer round:\n\n{curve_table(results)}\n"
    )
    paths["md"].write_text(text)
    paths["efficiency_md"].write_text(efficiency_table(results) + "\n")
    ref = results["reference"]["miou_no_void"] or 0.0
    plots.line_chart(
        paths["png"],
        {
            n: ([p["pixels"] for p in r["curve"]], [p["miou_no_void"] for p in r["curve"]])
            for n, r in results["strategies"].items()
        },
        xlabel="pixels annotated (whole pool)",
        ylabel="test mIoU (no Void)",
        title="Simulated annotator: mIoU against annotation effort",
        hlines={
            "fully labelled": ref,
            f"{100 * results['params']['target']:.0f} % of full": results["target_miou"],
        },
    )
    eff = results["efficiency"]
    plots.line_chart(
        paths["efficiency_png"],
        {
            label: ([e["scans"] for e in eff], [e[key] for e in eff])
            for label, key in (
                ("mIoU (no Void)", "miou_no_void"),
                ("oAcc", "oacc"),
                ("mAcc (no Void)", "macc_no_void"),
                ("AUPRC MI", "auprc_mi"),
            )
        },
        xlabel="fully labelled training scans",
        ylabel="test score",
        title="Data efficiency",
        integer_x=True,
    )
    return paths
