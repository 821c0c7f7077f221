"""The feature-ablation runner: the paper's accuracy-versus-cost question on the user's own data.

For each feature stack the same ensemble is trained on the same split (whole scans: train,
optional validation, test) and scored on the test scans as the paper's feature-comparison tables
do: oAcc, mAcc and mIoU with Void, mIoU without Void, per-class IoU and the AUPRC of mutual
information (and entropy) against the error mask, with the ensemble's training time (all members,
all epochs), training time per epoch, inference time per scan and parameter count. Outputs:
``ablation.json``, ``ablation.md``, ``ablation.html`` (top three of each metric column shaded dark,
medium and light blue) and ``ablation.png`` (global metrics and the per-class IoU heat map).
"""

from __future__ import annotations

import shutil
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from models.dataset import ScanSample
from models.infer import resolve_device
from models.tiling import TileParams
from models.train import TrainParams
from spherelabel.errors import ConfigError
from spherelabel.schemas import ClassSchema
from spherelabel.stacks import resolve

from .experiment import LogFn, evaluate_ensemble, member_list, quiet, train_ensemble
from .simulate import CPU_MEMBERS

DEFAULT_STACKS: tuple[str, ...] = ("IRZ", "CAP", "N3", "PCA", "IRZ_N3", "IRZ_N3_CAP")


class AblateParams(BaseModel):
    """Ablation settings (CPU-sized defaults; see ``spherelabel ablate --help`` for GPU ones)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    stacks: list[str] = Field(default_factory=lambda: list(DEFAULT_STACKS))
    members: list[str] = Field(default_factory=lambda: list(CPU_MEMBERS))
    epochs: int = Field(default=10, ge=1)
    patience: int = Field(default=5, ge=1)
    lr: float = Field(default=3e-3, gt=0)
    batch_size: int = Field(default=4, ge=2)
    tiles: TileParams = TileParams(n_tiles=4, buffer=16)
    test_fraction: float = Field(default=0.3, gt=0, lt=1)
    val_fraction: float = Field(default=0.0, ge=0, lt=1, description="of the non-test scans")
    seed: int = 0
    device: str = "auto"

    def canonical_stacks(self) -> list[str]:
        names = [resolve(s).name for s in self.stacks]
        if not names or len(set(names)) != len(names):
            raise ConfigError(f"stacks {self.stacks}: give each stack once")
        return names


def split_scans(
    samples: Sequence[ScanSample], test_fraction: float, val_fraction: float, *, seed: int
) -> tuple[list[ScanSample], list[ScanSample], list[ScanSample]]:
    """(train, val, test) by whole scans, shuffled with ``seed``: at least one test and one
    training scan; validation only when ``val_fraction > 0`` leaves a training scan."""
    n = len(samples)
    if n < 2:
        raise ConfigError(f"an ablation needs at least 2 labelled scans, got {n}")
    order = np.random.default_rng(seed).permutation(n)
    n_test = min(max(round(n * test_fraction), 1), n - 1)
    rest = n - n_test
    n_val = min(round(rest * val_fraction), rest - 1) if val_fraction > 0 else 0
    test = [samples[i] for i in order[:n_test]]
    val = [samples[i] for i in order[n_test : n_test + n_val]]
    train = [samples[i] for i in order[n_test + n_val :]]
    return train, val, test


def run_ablation(
    samples: Sequence[ScanSample],
    *,
    schema: ClassSchema,
    params: AblateParams,
    work_dir: Path | None = None,
    log: LogFn = quiet,
) -> dict[str, Any]:
    """Train and score the ensemble once per stack (module docstring); JSON-ready results."""
    names = member_list(params.members)
    stacks = params.canonical_stacks()
    device = resolve_device(params.device)
    labelled = [s for s in samples if s.labels is not None]
    train, val, test = split_scans(
        labelled, params.test_fraction, params.val_fraction, seed=params.seed
    )
    for s in labelled:  # fail before any training when a stack's channels are missing
        for stack in stacks:
            s.select(resolve(stack).channels)
    own = work_dir is None
    root = Path(tempfile.mkdtemp(prefix="spherelabel-ablate-")) if work_dir is None else work_dir
    train_params = TrainParams(
        epochs=params.epochs,
        patience=params.patience,
        lr=params.lr,
        batch_size=params.batch_size,
        tiles=params.tiles,
        seed=params.seed,
        device=params.device,
    )
    rows = []
    t0 = time.perf_counter()
    try:
        for stack in stacks:
            log(f"[{time.perf_counter() - t0:6.0f} s] stack {stack}: training {', '.join(names)}")
            ensemble = train_ensemble(
                names,
                train,
                val,
                schema=schema,
                stack=stack,
                params=train_params,
                out_dir=root / stack,
            )
            scores = evaluate_ensemble(ensemble, test, schema=schema, device=device)
            epochs = sum(ensemble.epochs)
            rows.append(
                {
                    "stack": stack,
                    "channels": len(resolve(stack).channels),
                    **{
                        k: scores.get(k)
                        for k in (
                            "oacc",
                            "macc",
                            "miou",
                            "miou_no_void",
                            "macc_no_void",
                            "auprc_mi",
                            "auprc_entropy",
                            "mean_mi",
                        )
                    },
                    "iou": scores.get("iou"),
                    "train_s": ensemble.train_s,
                    "train_s_per_epoch": ensemble.train_s / epochs if epochs else None,
                    "epochs": ensemble.epochs,
                    "infer_s_per_scan": scores["infer_s_per_scan"],
                    "parameters": ensemble.parameters,
                }
            )
            log(f"stack {stack}: mIoU {scores['miou']:.4f}, no Void {scores['miou_no_void']:.4f}")
            shutil.rmtree(root / stack, ignore_errors=True)
    finally:
        if own:
            shutil.rmtree(root, ignore_errors=True)
    return {
        "params": params.model_dump(),
        "classes": schema.names,
        "split": {
            k: [s.name for s in v] for k, v in (("train", train), ("val", val), ("test", test))
        },
        "grid": list(labelled[0].shape),
        "rows": rows,
        "seconds": time.perf_counter() - t0,
    }


GLOBAL = (("oAcc", "oacc"), ("mAcc", "macc"), ("mIoU", "miou"))
COST = (
    ("train (s)", "train_s"),
    ("train/epoch (s)", "train_s_per_epoch"),
    ("infer/scan (s)", "infer_s_per_scan"),
    ("params (M)", "parameters"),
)


def table_rows(results: dict[str, Any]) -> tuple[list[str], list[list[Any]], dict[int, bool]]:
    """Headers, rows and the ranked columns (index -> higher is better) of the comparison table:
    the paper's layout (#channels, stack, global metrics, IoU per class, mIoU without Void) plus
    AUPRC and the costs (lower is better, not shaded)."""
    classes = results["classes"]
    headers = [
        "#ch",
        "stack",
        *(h for h, _ in GLOBAL),
        *(f"IoU {c}" for c in classes),
        "mIoU (no Void)",
        "AUPRC MI",
        *(h for h, _ in COST),
    ]
    rows = []
    for r in results["rows"]:
        iou = r["iou"] or [None] * len(classes)
        cost = [r[k] for _, k in COST]
        cost[-1] = r["parameters"] / 1e6
        rows.append(
            [
                r["channels"],
                r["stack"],
                *(r[k] for _, k in GLOBAL),
                *iou,
                r["miou_no_void"],
                r["auprc_mi"],
                *cost,
            ]
        )
    ranked = {j: True for j in range(2, 2 + len(GLOBAL) + len(classes) + 2)}
    return headers, rows, ranked


def write_outputs(results: dict[str, Any], out: Path) -> dict[str, Path]:
    """ablation.json, .md, .html and .png in ``out``; returns their paths."""
    import json

    from spherelabel.report import html, plots

    from .bench.report import markdown_table

    out.mkdir(parents=True, exist_ok=True)
    headers, rows, ranked = table_rows(results)
    paths = {
        "json": out / "ablation.json",
        "md": out / "ablation.md",
        "html": out / "ablation.html",
        "png": out / "ablation.png",
    }
    paths["json"].write_text(json.dumps(results, indent=1, default=float))
    md_rows = [[("–" if v is None else v) for v in row] for row in rows]
    paths["md"].write_text(markdown_table(headers, md_rows) + "\n")
    stacks = [r["stack"] for r in results["rows"]]
    plots.line_chart(
        out / "ablation_global.png",
        {h: (list(range(len(stacks))), [r[k] for r in results["rows"]]) for h, k in GLOBAL},
        xlabel="feature stack",
        xticklabels=stacks,
        ylabel="score",
        title="Global metrics per feature stack",
    )
    iou = np.array(
        [[np.nan if v is None else v for v in (r["iou"] or [])] for r in results["rows"]],
        dtype=np.float64,
    )
    plots.heatmap(
        paths["png"],
        iou,
        rows=stacks,
        cols=results["classes"],
        vmin=0,
        vmax=1,
        cmap="Blues",
        title="Per-class IoU per feature stack",
    )
    page = html.Page(
        "Feature ablation",
        intro=(
            f"Ensemble {', '.join(results['params']['members'])}; train "
            f"{len(results['split']['train'])} / val {len(results['split']['val'])} / test "
            f"{len(results['split']['test'])} scans on a {results['grid'][0]} × "
            f"{results['grid'][1]} grid. Top three of each metric column shaded (dark = best)."
        ),
    )
    page.add("table", "Comparison", html.table(headers, rows, ranked=ranked))
    page.add(
        "figures",
        "Figures",
        html.figure("ablation_global.png", "Global metrics"),
        html.figure("ablation.png", "Per-class IoU"),
    )
    page.write(paths["html"])
    paths["global_png"] = out / "ablation_global.png"
    return paths
