"""The simulated-annotator benchmark: which correction strategy buys the most mIoU per pixel?

Protocol (``run_simulation``):
1. a pool of ``pool_scans`` scans with ground truth, seeded with ``seed_pixels`` ground-truth
   pixels each (random small blocks, the same seeds for every strategy), and ``test_scans``
   held-out, fully labelled scans;
2. round 0: the ensemble is trained from scratch on the seed labels (once, shared by all
   strategies) and scored on the test scans;
3. each round, per strategy: the ensemble predicts the pool, the strategy picks up to ``budget``
   pixels over the pool (``spherelabel.oracle``), the oracle copies the ground truth there, the
   ensemble is fine-tuned (warm start from its last checkpoints, ``finetune_epochs``) and scored;
4. the reference: the ensemble trained once from scratch on the fully labelled pool
   (``full_epochs``, by default as many epochs as a strategy's whole run); the pixels each
   strategy needs to reach ``target`` (95 %) of its mIoU are interpolated on its curve;
5. data efficiency (the paper's Fig. data-efficiency): ensembles trained from scratch on the first
   ``n`` fully labelled pool scans for each ``n`` in ``efficiency_sizes`` (the reference is
   ``n = pool_scans``).

mIoU is without Void (Void is known from the density map and scores 1 trivially), over the test
scans' pixels with a return. Training uses no validation scans (the best epoch by training loss).

The work after round 0 is independent jobs (one per strategy, one per data-efficiency size) and
round 0 is one job per member; with ``workers`` > 1 they run in that many spawned processes, each
with ``threads // workers`` torch threads: on a small CPU box, two 1-thread processes finish the
same work much sooner than one 2-thread process (small convolutions scale poorly over threads,
and a second thread waits whenever another job preempts it). Results do not depend on
``workers`` beyond floating-point rounding (thread counts): every job seeds its generators.
"""

from __future__ import annotations

import multiprocessing
import os
import shutil
import tempfile
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field, field_validator

from models.checkpoint import load_checkpoint
from models.dataset import ScanSample
from models.infer import resolve_device
from models.tiling import TileParams
from models.train import ClassWeighting, LossKind, TrainParams, train_member
from spherelabel.errors import ConfigError
from spherelabel.oracle import (
    STRATEGIES,
    OracleParams,
    PoolScan,
    annotate,
    empty_labels,
    queue_candidates,
)
from spherelabel.oracle import seed_labels as seed_scan
from spherelabel.oracle import select as select_pixels
from spherelabel.scan import UNLABELLED
from spherelabel.schemas import ClassSchema, load_schema
from spherelabel.selection import top_classes

from .experiment import (
    Ensemble,
    LogFn,
    member_file,
    member_list,
    predict_all,
    quiet,
    score_predictions,
    synthetic_samples,
    train_ensemble,
)

CPU_MEMBERS: tuple[str, ...] = ("unet_tiny", "segformer_mitb0", "deeplabv3p_mnv2")


class SimulateParams(BaseModel):
    """Benchmark settings; the defaults ran in 6.5 min on 2 CPU cores (docs/benchmarks.md).

    A GPU runs the paper's scale (``spherelabel simulate --help`` lists the settings): 0.25° grid,
    12 pool + 4 test scans, the paper's three members, 40 epochs, 5 rounds of 100 000 pixels,
    ``workers=1``.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    strategies: list[str] = Field(default_factory=lambda: list(STRATEGIES))
    rounds: int = Field(default=3, ge=1)
    budget: int = Field(default=4000, ge=1, description="pixels per round, whole pool")
    seed_pixels: int = Field(default=400, ge=1, description="seed pixels per pool scan")
    seed_block: int = Field(default=4, ge=1, description="side of the seed blocks (pixels)")
    pool_scans: int = Field(default=4, ge=1)
    test_scans: int = Field(default=2, ge=1)
    preset: str = "mangrove"
    step_deg: float = Field(default=1.0, gt=0, le=5)
    stack: str = "IRZ_N3_CAP"
    members: list[str] = Field(default_factory=lambda: list(CPU_MEMBERS))
    epochs: int = Field(default=8, ge=1, description="round-0 training from scratch")
    finetune_epochs: int = Field(default=2, ge=1)
    full_epochs: int | None = Field(default=None, ge=1, description="None: epochs + rounds·ft")
    lr: float = Field(default=3e-3, gt=0)
    finetune_lr: float | None = Field(default=None, gt=0, description="None: lr")
    batch_size: int = Field(default=4, ge=2)
    tiles: TileParams = TileParams(n_tiles=4, buffer=16)
    self_train: bool = Field(default=False, description="also learn from confident pseudo-labels")
    tta_views: int = Field(default=1, ge=1, description="test-time views per member (inference)")
    mc_samples: int = Field(default=1, ge=1, description="MC-dropout passes per view (inference)")
    head_dropout: float = Field(default=0.0, ge=0, lt=1, description="dropout before the head")
    loss: LossKind = "dice_ce"
    class_weighting: ClassWeighting = "median_frequency"
    rare_repeat: int = Field(default=2, ge=1, description="epoch repeats of rare-class tiles")
    efficiency_sizes: list[int] = Field(default_factory=lambda: [1, 2])
    target: float = Field(default=0.95, gt=0, le=1)
    oracle: OracleParams = OracleParams()
    seed: int = 0
    device: str = "auto"
    workers: int | None = Field(
        default=None, ge=1, description="processes; None: 2 on a CPU (1 on a small box), 1 on a GPU"
    )

    @field_validator("strategies")
    @classmethod
    def _known(cls, value: list[str]) -> list[str]:
        bad = [s for s in value if s not in STRATEGIES]
        if bad or not value or len(set(value)) != len(value):
            raise ValueError(f"strategies {value}: name each of {', '.join(STRATEGIES)} once")
        return value

    @property
    def view_options(self) -> dict[str, int]:
        """``predict_all``'s test-time views and MC-dropout passes."""
        return {"views": self.tta_views, "mc_samples": self.mc_samples}

    @property
    def reference_epochs(self) -> int:
        return self.full_epochs or self.epochs + self.rounds * self.finetune_epochs

    def train_params(self, *, epochs: int, lr: float | None = None) -> TrainParams:
        return TrainParams(
            epochs=epochs,
            patience=epochs,
            lr=lr or self.lr,
            batch_size=self.batch_size,
            tiles=self.tiles,
            seed=self.seed,
            device=self.device,
            class_weighting=self.class_weighting,
            rare_repeat=self.rare_repeat,
            loss=self.loss,
            head_dropout=self.head_dropout,
        )


def pixels_to_reach(curve: Sequence[dict[str, Any]], target: float) -> float | None:
    """Pixels annotated where the curve first reaches ``target`` mIoU (linear between rounds);
    None when it never does."""
    prev = None
    for point in curve:
        y = point["miou_no_void"]
        if y is not None and y >= target:
            if prev is None or prev["miou_no_void"] is None:
                return float(point["pixels"])
            x0, y0 = prev["pixels"], prev["miou_no_void"]
            t = (target - y0) / (y - y0) if y > y0 else 1.0
            return float(x0 + t * (point["pixels"] - x0))
        prev = point
    return None


def _pool(samples: Sequence[ScanSample], schema: ClassSchema) -> list[PoolScan]:
    void_id = 0 if schema.void is None else schema.void
    pool = []
    for s in samples:
        if s.labels is None:
            raise ConfigError(f"pool scan {s.name} has no ground truth")
        pool.append(PoolScan(s.name, s.labels, s.void, empty_labels(s.void, void_id)))
    return pool


def _training_set(
    samples: Sequence[ScanSample],
    pool: Sequence[PoolScan],
    stats: Sequence[Any] | None,
) -> list[ScanSample]:
    """The pool as the annotators left it; with ``stats``, unlabelled pixels carry pseudo-labels."""
    out = []
    for i, (s, p) in enumerate(zip(samples, pool, strict=True)):
        if stats is None:
            out.append(replace(s, labels=p.labels.copy(), verified=None, confidence=None))
            continue
        human = (p.labels != UNLABELLED) | p.void
        labels = np.where(human, p.labels, stats[i].pseudo_label).astype(np.uint8)
        conf = np.where(human, 1.0, stats[i].confidence).astype(np.float32)
        out.append(replace(s, labels=labels, verified=human, confidence=conf))
    return out


def _point(
    round_: int, pool: Sequence[PoolScan], corrected: int, scores: dict[str, Any], train_s: float
) -> dict[str, Any]:
    keys = (
        "miou_no_void",
        "miou",
        "oacc",
        "oacc_no_void",
        "macc",
        "auprc_mi",
        "auprc_entropy",
        "error_rate",
        "ece",
        "mean_mi",
    )
    return {
        "round": round_,
        "pixels": sum(p.labelled_pixels for p in pool),
        "corrected": corrected,
        **{k: scores.get(k) for k in keys},
        "iou": scores.get("iou"),
        "train_s": train_s,
    }


def run_simulation(
    params: SimulateParams,
    *,
    pool_samples: Sequence[ScanSample] | None = None,
    test_samples: Sequence[ScanSample] | None = None,
    schema: ClassSchema | None = None,
    work_dir: Path | None = None,
    log: LogFn = quiet,
) -> dict[str, Any]:
    """Run the benchmark (module docstring); returns JSON-ready results.

    pool_samples/test_samples: labelled scans to use instead of synthetic ones (both or neither).
    work_dir: where checkpoints go (kept); default a temporary folder removed at the end.
    """
    names = member_list(params.members)
    device = resolve_device(params.device)
    t_start = time.perf_counter()
    if (pool_samples is None) != (test_samples is None):
        raise ConfigError("give both pool and test scans, or neither (synthetic)")
    if pool_samples is None or test_samples is None:
        n = params.pool_scans + params.test_scans
        log(f"generating {n} synthetic {params.preset} scans at {params.step_deg}°")
        samples = synthetic_samples(
            params.preset,
            range(params.seed, params.seed + n),
            step_deg=params.step_deg,
            stacks=[params.stack],
        )
        pool_samples, test_samples = samples[: params.pool_scans], samples[params.pool_scans :]
        schema = schema or load_schema(str(samples[0].manifest["source"]["schema"]))
    if schema is None:
        raise ConfigError("a class schema is needed for the given scans")
    own_dir = work_dir is None
    root = Path(tempfile.mkdtemp(prefix="spherelabel-simulate-")) if work_dir is None else work_dir
    try:
        return _run(
            params,
            names,
            list(pool_samples),
            list(test_samples),
            schema,
            root,
            device,
            log,
            t_start,
        )
    finally:
        if own_dir:
            shutil.rmtree(root, ignore_errors=True)


def _workers(params: SimulateParams, device: torch.device) -> int:
    if params.workers is not None:
        return params.workers
    return 1 if device.type != "cpu" else max(1, min(2, os.cpu_count() or 1))


def _init_worker(threads: int) -> None:
    torch.set_num_threads(threads)


class _Jobs:
    """Run ``fn(*args)`` jobs inline (one worker) or in spawned processes, results in order."""

    def __init__(self, workers: int) -> None:
        self.pool: ProcessPoolExecutor | None = None
        if workers > 1:
            threads = max(1, torch.get_num_threads() // workers)
            self.pool = ProcessPoolExecutor(
                workers,
                mp_context=multiprocessing.get_context("spawn"),
                initializer=_init_worker,
                initargs=(threads,),
            )

    def map(self, jobs: Sequence[tuple[Callable[..., Any], tuple[Any, ...]]]) -> list[Any]:
        if self.pool is None:
            return [fn(*args) for fn, args in jobs]
        futures: list[Future[Any]] = [self.pool.submit(fn, *args) for fn, args in jobs]
        return [f.result() for f in futures]

    def close(self) -> None:
        if self.pool is not None:
            self.pool.shutdown(cancel_futures=True)


def _stamp(log: LogFn, t_start: float, text: str) -> None:
    # perf_counter is CLOCK_MONOTONIC on Linux: comparable across the worker processes
    log(f"[{time.perf_counter() - t_start:6.0f} s] {text}")


def _load(folder: Path, names: Sequence[str], device: torch.device, train_s: float) -> Ensemble:
    files = [member_file(folder, i, n) for i, n in enumerate(names)]
    return Ensemble([load_checkpoint(f, device=device) for f in files], files, train_s)


def _member_job(
    index: int,
    name: str,
    train: list[ScanSample],
    schema: ClassSchema,
    stack: str,
    params: TrainParams,
    out_dir: Path,
) -> float:
    """Round 0 of member ``index`` (seed + index, as ``train_ensemble``); returns seconds."""
    t0 = time.perf_counter()
    out_dir.mkdir(parents=True, exist_ok=True)
    train_member(
        name,
        train,
        [],
        schema=schema,
        stack=stack,
        params=params.model_copy(update={"seed": params.seed + index}),
        out=member_file(out_dir, index, name),
    )
    return time.perf_counter() - t0


def _strategy_job(
    params: SimulateParams,
    names: list[str],
    strategy: str,
    pool_samples: list[ScanSample],
    test_samples: list[ScanSample],
    seeded: list[PoolScan],
    schema: ClassSchema,
    root: Path,
    start: dict[str, Any],
    log: LogFn,
    t_start: float,
) -> dict[str, Any]:
    """The rounds of one strategy from the shared round-0 checkpoints; returns its curve."""
    device = resolve_device(params.device)
    tune = params.train_params(epochs=params.finetune_epochs, lr=params.finetune_lr)
    pool = [replace(p, labels=p.labels.copy()) for p in seeded]
    prev_dir = root / "round0"
    ensemble = _load(prev_dir, names, device, 0.0)
    curve = [start]
    srng = np.random.default_rng([params.seed, STRATEGIES.index(strategy)])
    for r in range(1, params.rounds + 1):
        stats, _ = predict_all(ensemble, pool_samples, device=device, **params.view_options)
        cands, top = None, []
        if strategy == "queue":
            cands = queue_candidates(pool, stats, [s.cube for s in pool_samples], params.oracle)
            top = top_classes(cands, 20, params=params.oracle.selection)
        picks = select_pixels(
            strategy, pool, stats, params.budget, params=params.oracle, rng=srng, candidates=cands
        )
        done = [
            annotate(p, m, st.pseudo_label) for p, m, st in zip(pool, picks, stats, strict=True)
        ]
        out_dir = root / strategy / f"round{r}"
        train = _training_set(pool_samples, pool, stats if params.self_train else None)
        ensemble = train_ensemble(
            names,
            train,
            [],
            schema=schema,
            stack=params.stack,
            params=tune,
            out_dir=out_dir,
            init_dir=prev_dir,
        )
        if prev_dir != root / "round0":
            shutil.rmtree(prev_dir, ignore_errors=True)
        prev_dir = out_dir
        test_stats, _ = predict_all(ensemble, test_samples, device=device, **params.view_options)
        scores = score_predictions(test_stats, test_samples, schema)
        point = _point(r, pool, sum(d.corrected for d in done), scores, ensemble.train_s)
        point["round_pixels"] = sum(d.annotated for d in done)
        if cands is not None:
            point["top20_classes"] = len(set(top))
        curve.append(point)
        _stamp(
            log,
            t_start,
            f"{strategy} round {r}: +{point['round_pixels']} pixels "
            f"({point['corrected']} corrected), mIoU {point['miou_no_void']:.4f}",
        )
    return {"curve": curve}


_EFFICIENCY_KEYS = (
    "miou_no_void",
    "miou",
    "oacc",
    "oacc_no_void",
    "macc",
    "macc_no_void",
    "auprc_mi",
    "auprc_entropy",
    "error_rate",
    "ece",
    "mean_mi",
)


def _efficiency_job(
    params: SimulateParams,
    names: list[str],
    n: int,
    pool_samples: list[ScanSample],
    test_samples: list[ScanSample],
    schema: ClassSchema,
    root: Path,
    log: LogFn,
    t_start: float,
) -> tuple[dict[str, Any], dict[str, Any]]:
    """Train from scratch on the first ``n`` fully labelled pool scans; (row, full scores)."""
    device = resolve_device(params.device)
    full = train_ensemble(
        names,
        pool_samples[:n],
        [],
        schema=schema,
        stack=params.stack,
        params=params.train_params(epochs=params.reference_epochs),
        out_dir=root / f"full{n}",
    )
    full_stats, infer_s = predict_all(full, test_samples, device=device, **params.view_options)
    scores = score_predictions(full_stats, test_samples, schema)
    pixels = sum(
        np.count_nonzero(~s.void & (s.labels != UNLABELLED))
        for s in pool_samples[:n]
        if s.labels is not None
    )
    row = {
        "scans": n,
        "pixels": int(pixels),
        **{k: scores.get(k) for k in _EFFICIENCY_KEYS},
        "train_s": full.train_s,
    }
    shutil.rmtree(root / f"full{n}", ignore_errors=True)
    _stamp(log, t_start, f"{n} fully labelled scan(s): mIoU {row['miou_no_void']:.4f}")
    return row, {"iou": scores.get("iou"), "infer_s_per_scan": infer_s}


def _run(
    params: SimulateParams,
    names: list[str],
    pool_samples: list[ScanSample],
    test_samples: list[ScanSample],
    schema: ClassSchema,
    root: Path,
    device: torch.device,
    log: LogFn,
    t_start: float,
) -> dict[str, Any]:
    rng = np.random.default_rng(params.seed)
    seeded = _pool(pool_samples, schema)
    for p in seeded:
        seed_scan(p, params.seed_pixels, side=params.seed_block, rng=rng)
    pool_pixels = sum(int(np.count_nonzero(p.annotatable())) + p.labelled_pixels for p in seeded)
    workers = _workers(params, device)
    jobs = _Jobs(workers)
    try:
        _stamp(
            log,
            t_start,
            f"round 0: training {', '.join(names)} on {len(seeded)} seeded scans "
            f"({workers} process(es))",
        )
        first = params.train_params(epochs=params.epochs)
        seed_set = _training_set(pool_samples, seeded, None)
        t0 = time.perf_counter()
        jobs.map(
            [
                (_member_job, (i, n, seed_set, schema, params.stack, first, root / "round0"))
                for i, n in enumerate(names)
            ]
        )
        base = _load(root / "round0", names, device, time.perf_counter() - t0)
        base_stats, _ = predict_all(base, test_samples, device=device, **params.view_options)
        scores0 = score_predictions(base_stats, test_samples, schema)
        start = _point(0, seeded, 0, scores0, base.train_s)
        _stamp(
            log, t_start, f"round 0: mIoU {start['miou_no_void']:.4f} at {start['pixels']} pixels"
        )

        sizes = sorted({n for n in params.efficiency_sizes if 0 < n < len(pool_samples)})
        sizes.append(len(pool_samples))
        common = (pool_samples, test_samples)
        # the longest jobs first: the full-pool reference, then the strategies, then the rest
        order: list[tuple[Callable[..., Any], tuple[Any, ...]]] = [
            (_efficiency_job, (params, names, sizes[-1], *common, schema, root, log, t_start)),
            *[
                (
                    _strategy_job,
                    (params, names, st, *common, seeded, schema, root, start, log, t_start),
                )
                for st in params.strategies
            ],
            *[
                (_efficiency_job, (params, names, n, *common, schema, root, log, t_start))
                for n in reversed(sizes[:-1])
            ],
        ]
        _stamp(
            log,
            t_start,
            f"{len(params.strategies)} strategies and {len(sizes)} data-efficiency sizes "
            f"(reference: {len(pool_samples)} full scans, {params.reference_epochs} epochs)",
        )
        done = jobs.map(order)
    finally:
        jobs.close()
    n_st = len(params.strategies)
    strategies = dict(zip(params.strategies, done[1 : 1 + n_st], strict=True))
    reference_row, reference_extra = done[0]
    efficiency = [row for row, _ in reversed(done[1 + n_st :])] + [reference_row]
    reference = {**reference_row, **reference_extra}
    target = params.target * float(reference["miou_no_void"] or 0.0)
    for result in strategies.values():
        result["pixels_to_target"] = pixels_to_reach(result["curve"], target)
    counts = np.zeros(schema.num_classes, dtype=np.int64)
    for t in test_samples:
        if t.labels is not None:
            known = ~t.void & (t.labels != UNLABELLED)
            counts += np.bincount(t.labels[known], minlength=schema.num_classes)[: len(counts)]
    return {
        "params": params.model_dump(),
        "workers": workers,
        "classes": schema.names,
        "class_share": (counts / max(int(counts.sum()), 1)).tolist(),
        "pool": [s.name for s in pool_samples],
        "test": [s.name for s in test_samples],
        "grid": list(pool_samples[0].shape),
        "pool_pixels": pool_pixels,
        "reference": reference,
        "target_miou": target,
        "strategies": strategies,
        "comparison": compare(strategies),
        "efficiency": efficiency,
        "seconds": time.perf_counter() - t_start,
    }


def compare(strategies: dict[str, Any], *, base: str = "random") -> dict[str, Any]:
    """For each strategy against ``base`` at the same rounds (equal pixel budgets): the mean mIoU
    gain over rounds >= 1, rounds better, and the gain at equal pixels by interpolation."""
    if base not in strategies:
        return {}
    ref = strategies[base]["curve"][1:]
    out = {}
    for name, result in strategies.items():
        if name == base:
            continue
        curve = result["curve"][1:]
        gains = [
            a["miou_no_void"] - b["miou_no_void"]
            for a, b in zip(curve, ref, strict=False)
            if a["miou_no_void"] is not None and b["miou_no_void"] is not None
        ]
        xs = [p["pixels"] for p in ref]
        ys = [p["miou_no_void"] for p in ref]
        at_equal = [
            p["miou_no_void"] - float(np.interp(p["pixels"], xs, ys))
            for p in curve
            if p["miou_no_void"] is not None and None not in ys
        ]
        out[f"{name}_vs_{base}"] = {
            "mean_gain": float(np.mean(gains)) if gains else None,
            "rounds_better": int(sum(g > 0 for g in gains)),
            "rounds": len(gains),
            "mean_gain_equal_pixels": float(np.mean(at_equal)) if at_equal else None,
        }
    return out
