"""Training of one ensemble member (members train independently, so workers can run them apart).

Per epoch every training scan is augmented as a sphere allows (a random circular azimuth shift,
a horizontal flip, optionally a shuffle of the channels within each 3-channel group), cut into
tiles with wrapping buffers, and the tiles of all scans are shuffled into batches. The loss is
0.5 Dice + 0.5 CE on tile cores with per-pixel weights (``losses``), times a weight per class from
the training labels (median frequency by default: rare and thin classes count more), and tiles
holding a rare class are seen ``rare_repeat`` times per epoch. Adam; after each epoch the
member is scored on the validation scans and the best epoch (validation mIoU without Void) is kept;
training stops after ``patience`` epochs without improvement, after ``epochs``, or once
``time_budget_s`` has passed. Without validation scans the training loss decides instead. Tiles
whose core holds no labelled pixel are left out (they carry no loss). Mixed precision on CUDA;
channels-last memory layout (faster convolutions on CPU). ``progress`` is called after every
batch, so a callback that raises (a cancelled job) stops training within one step.
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field
from torch import nn

from spherelabel.errors import ConfigError
from spherelabel.progress import ProgressFn, no_progress, scaled
from spherelabel.scan import UNLABELLED
from spherelabel.schemas import ClassSchema
from spherelabel.temperature import ece_before_after, fit_temperature

from .checkpoint import (
    CheckpointMeta,
    TrainedScan,
    read_checkpoint,
    save_checkpoint,
    software_versions,
)
from .dataset import ScanSample
from .dropout import HeadDropout
from .infer import autocast, evaluate, member_logits, member_probs, resolve_device
from .inputs import InputSpec, fit_input_spec, stack_channels
from .losses import class_weights, pixel_weights, training_loss, void_logits
from .members import EncoderWeights, Fusion, MemberConfig, build_member
from .tiling import TileParams, core_mask, cut_tiles, plan_tiles

ClassWeighting = Literal["none", "median_frequency", "effective_number"]
LossKind = Literal["dice_ce", "lovasz_ce"]


class TrainParams(BaseModel):
    """Training options (saved in the checkpoint)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    epochs: int = Field(default=50, ge=1)
    patience: int = Field(default=5, ge=1, description="epochs without improvement before stopping")
    lr: float = Field(default=1e-3, gt=0, description="Adam learning rate")
    weight_decay: float = Field(default=0.0, ge=0)
    batch_size: int = Field(default=5, ge=2, description="tiles per step (>= 2 for batch norm)")
    tiles: TileParams = TileParams()
    fusion: Fusion = "multi"
    seed: int = 0
    device: str = "auto"
    amp: bool = Field(default=True, description="float16 mixed precision on CUDA")
    shift: bool = Field(default=True, description="random circular azimuth shift")
    flip: bool = Field(default=True, description="random horizontal (azimuth) flip")
    channel_shuffle: bool = Field(default=False, description="shuffle channels within each group")
    pseudo_weight: float = Field(
        default=0.3, ge=0, le=1, description="loss weight of a pseudo-label"
    )
    pseudo_threshold: float = Field(
        default=0.9, ge=0, le=1, description="min confidence of a pseudo-label"
    )
    loss: LossKind = Field(
        default="dice_ce", description="dice_ce (the paper's) or lovasz_ce (Lovász-softmax + CE)"
    )
    dice_share: float = Field(default=0.5, ge=0, le=1, description="Dice (or Lovász) share")
    head_dropout: float = Field(
        default=0.0, ge=0, lt=1, description="channel dropout before the head (MC-dropout)"
    )
    class_weighting: ClassWeighting = Field(
        default="median_frequency",
        description="loss weight per class from the training labels (rare classes count more)",
    )
    max_class_weight: float = Field(default=10.0, ge=1)
    rare_share: float = Field(
        default=0.05, ge=0, le=1, description="a class under this share of labels is rare"
    )
    rare_repeat: int = Field(
        default=2, ge=1, description="times a tile holding a rare class is seen per epoch"
    )
    precise_bn: bool = Field(
        default=True, description="recompute batch-norm statistics after each epoch"
    )
    time_budget_s: float | None = Field(
        default=None,
        gt=0,
        description="no new epoch starts after this many seconds (early stopping still applies)",
    )


@dataclass
class EpochReport:
    """What the ``on_epoch`` callback receives after each epoch."""

    epoch: int
    train_loss: float
    val: dict[str, Any] | None
    score: float
    best: bool
    seconds: float


@dataclass
class TrainResult:
    """The best epoch's model and meta; ``val_probs``: its (K, H, W) float16 probabilities on
    each labelled validation scan, in order (empty without validation scans)."""

    model: nn.Module
    meta: CheckpointMeta
    history: list[EpochReport] = field(default_factory=list)
    val_probs: list[np.ndarray] = field(default_factory=list)

    @property
    def best_epoch(self) -> int:
        return int(self.meta.metrics.get("best_epoch", 0))


@dataclass
class _Prepared:
    """A training scan as tensors: normalised image, labels and loss weights (before tiling)."""

    image: torch.Tensor  # (C, H, W) float32
    labels: torch.Tensor  # (H, W) int64
    weight: torch.Tensor  # (H, W) float32


def train_member(
    name: str,
    train: Sequence[ScanSample],
    val: Sequence[ScanSample],
    *,
    schema: ClassSchema,
    stack: str,
    params: TrainParams | None = None,
    encoder_weights: EncoderWeights = None,
    init_from: str | Path | None = None,
    out: str | Path | None = None,
    on_epoch: Callable[[EpochReport], None] | None = None,
    progress: ProgressFn = no_progress,
) -> TrainResult:
    """Train member ``name`` on labelled ``train`` scans; return the best epoch's weights and meta.

    init_from: warm start from an earlier checkpoint of the same member, stack and classes (its
        normalisation is kept). out: if given, the best checkpoint is (re)written there whenever
        it improves, so an interrupted run leaves the best so far.
    """
    params = params or TrainParams()
    if schema.void is None:
        raise ConfigError(f"class schema {schema.name} has no Void class", hint="set void = 0")
    labelled = [s for s in train if s.labels is not None]
    val = [s for s in val if s.labels is not None]
    if not labelled:
        raise ConfigError("no labelled training scan", hint="pass labelled scans or --masks")
    device = resolve_device(params.device)
    torch.manual_seed(params.seed)
    rng = np.random.default_rng(params.seed)

    warm = read_checkpoint(init_from) if init_from is not None else None
    if warm is not None:
        inputs = warm[1].inputs
        if inputs.stack != stack_channels(stack)[0]:
            raise ConfigError(
                f"cannot warm start on stack {stack} from a checkpoint trained on {inputs.stack}",
                path=init_from,
                hint="warm start from a checkpoint of the same member, stack and classes",
            )
    else:
        inputs = fit_input_spec(
            stack,
            [s.select(stack_channels(stack)[1]) for s in labelled],
            [s.void for s in labelled],
        )
    config = MemberConfig(
        name=name,
        in_channels=inputs.in_channels,
        num_classes=schema.num_classes,
        fusion=params.fusion if inputs.in_channels > 3 else "early",
    )
    model = build_member(config, encoder_weights=None if warm else encoder_weights)
    if warm is not None:
        _warm_start(model, config, schema, warm, init_from)
    dropout = HeadDropout(model, params.head_dropout) if params.head_dropout > 0 else None
    model.to(device).to(memory_format=torch.channels_last)
    opt = torch.optim.Adam(model.parameters(), lr=params.lr, weight_decay=params.weight_decay)
    scaler = torch.amp.GradScaler("cuda", enabled=params.amp and device.type == "cuda")
    data = [_prepare(s, inputs, schema.void, params) for s in labelled]
    counts = _class_counts(data, schema.num_classes)
    weights = class_weights(counts, kind=params.class_weighting, max_weight=params.max_class_weight)
    for d in data:
        d.weight = d.weight * weights[d.labels.clamp(0, schema.num_classes - 1)]
    rare = (counts > 0) & (counts < params.rare_share * counts.sum())
    groups = [list(range(3 * g, 3 * g + 3)) for g in range(inputs.in_channels // 3)]

    meta = CheckpointMeta(
        member=config,
        inputs=inputs,
        class_schema=schema,
        grid=dict(labelled[0].grid),
        tiles=params.tiles,
        trained_on=[TrainedScan(name=s.name, label_version=s.label_version) for s in labelled],
        train=params.model_dump(),
        encoder_init=_init_note(encoder_weights, init_from),
        software=software_versions(),
    )
    history: list[EpochReport] = []
    best_score, best_state, stale = -math.inf, copy.deepcopy(model.state_dict()), 0
    best_probs: list[np.ndarray] = []
    started = time.perf_counter()
    for epoch in range(1, params.epochs + 1):
        t0 = time.perf_counter()
        model.train()
        step = scaled(progress, (epoch - 1) / params.epochs, epoch / params.epochs)
        loss = _epoch(
            model, opt, scaler, data, groups, params, schema.void, device, rng, rare, step
        )
        scores = None
        probs: list[np.ndarray] = []
        if val:
            step(1.0, f"{name} epoch {epoch}: validating")
            scores = evaluate(
                model,
                inputs,
                params.tiles,
                val,
                num_classes=schema.num_classes,
                void_id=schema.void,
                device=device,
                probs=probs,
            )
        score = _score(scores, loss)
        improved = score > best_score or epoch == 1
        if improved:
            best_score, stale = score, 0
            best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
            best_probs = probs
            meta.metrics = {
                "best_epoch": epoch,
                "train_loss": loss,
                "val": scores,
                "val_scans": [s.name for s in val],
            }
            if out is not None:
                save_checkpoint(out, model, meta)
        else:
            stale += 1
        report = EpochReport(epoch, loss, scores, score, improved, time.perf_counter() - t0)
        history.append(report)
        if on_epoch is not None:
            on_epoch(report)
        progress(epoch / params.epochs, f"{name} epoch {epoch}: loss {loss:.4f}")
        if stale >= params.patience:
            break
        budget = params.time_budget_s
        if budget is not None and time.perf_counter() - started >= budget:
            break
    model.load_state_dict(best_state)
    if dropout is not None:
        dropout.remove()  # the saved member is a plain smp model; inference hooks its own
    if val:
        calibration, calibrated = _temperature(
            model.eval(), inputs, params.tiles, val, schema, device
        )
        meta.metrics.update(calibration)
        best_probs = calibrated or best_probs  # what inference of this member will give
    meta.metrics["epochs_run"] = len(history)
    meta.metrics["history"] = [
        {"epoch": h.epoch, "train_loss": h.train_loss, "score": h.score} for h in history
    ]
    if out is not None:
        save_checkpoint(out, model, meta)
    return TrainResult(model=model.eval(), meta=meta, history=history, val_probs=best_probs)


def _temperature(
    model: nn.Module,
    inputs: InputSpec,
    tiles: TileParams,
    val: Sequence[ScanSample],
    schema: ClassSchema,
    device: torch.device,
) -> tuple[dict[str, float], list[np.ndarray]]:
    """The temperature that calibrates the member on the validation scans' labelled pixels with
    a return, the ECE before and after (``spherelabel.temperature``), and each validation scan's
    (K, H, W) float16 probabilities with it applied, as inference computes them (the ensemble's
    join scores those; empty when there was nothing to fit)."""
    assert schema.void is not None
    raws, xs, ys = [], [], []
    for s in val:
        assert s.labels is not None
        image = inputs.normalise(s.select(inputs.channels), s.void)
        raw = member_logits(model, image, tiles, device=device)
        z = void_logits(raw[None], schema.void)[0]
        keep = ~s.void & (s.labels != UNLABELLED) & (s.labels != schema.void)
        raws.append(raw)
        xs.append(z.numpy()[:, keep].T)
        ys.append(s.labels[keep].astype(np.int64))
    x, y = np.concatenate(xs), np.concatenate(ys)
    if not len(y):
        return {}, []
    t = fit_temperature(x, y)
    before, after = ece_before_after(x, y, t)
    probs = [member_probs(raw / t, schema.void).numpy().astype(np.float16) for raw in raws]
    return {"temperature": t, "val_ece": before, "val_ece_calibrated": after}, probs


def _score(scores: dict[str, Any] | None, loss: float) -> float:
    """Early-stopping score: validation mIoU without Void, else the negative training loss."""
    if scores is None:
        return -loss
    value = scores.get("miou_no_void")
    return -math.inf if value is None else float(value)


def _init_note(encoder_weights: EncoderWeights, init_from: str | Path | None) -> str:
    if init_from is not None:
        return f"warm start from {init_from}"
    return "random" if encoder_weights is None else f"imagenet ({encoder_weights})"


def _warm_start(
    model: nn.Module,
    config: MemberConfig,
    schema: ClassSchema,
    warm: tuple[dict[str, torch.Tensor], CheckpointMeta],
    path: str | Path | None,
) -> None:
    state, meta = warm
    if meta.member != config or meta.class_schema.names != schema.names:
        raise ConfigError(
            f"cannot warm start {config.name} ({config.in_channels} ch, {schema.name}) from "
            f"{meta.member.name} ({meta.member.in_channels} ch, {meta.class_schema.name})",
            path=path,
            hint="warm start from a checkpoint of the same member, stack and classes",
        )
    model.load_state_dict(state)


def _class_counts(data: Sequence[_Prepared], k: int) -> torch.Tensor:
    """(K,) float64 loss weight per class summed over the training pixels (before class weights)."""
    counts = torch.zeros(k, dtype=torch.float64)
    for d in data:
        on = d.weight > 0
        counts += torch.bincount(d.labels[on], weights=d.weight[on].double(), minlength=k)[:k]
    return counts


def _prepare(sample: ScanSample, inputs: InputSpec, void_id: int, p: TrainParams) -> _Prepared:
    image = torch.from_numpy(inputs.normalise(sample.select(inputs.channels), sample.void))
    assert sample.labels is not None
    labels = torch.from_numpy(sample.labels.astype(np.int64))
    weight = pixel_weights(
        labels,
        torch.from_numpy(sample.void),
        void_id=void_id,
        verified=None if sample.verified is None else torch.from_numpy(sample.verified),
        confidence=None if sample.confidence is None else torch.from_numpy(sample.confidence),
        threshold=p.pseudo_threshold,
        pseudo_weight=p.pseudo_weight,
    )
    return _Prepared(image, labels, weight)


def augment(
    image: torch.Tensor,
    labels: torch.Tensor,
    weight: torch.Tensor,
    *,
    rng: np.random.Generator,
    groups: list[list[int]],
    shift: bool,
    flip: bool,
    channel_shuffle: bool,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Sphere-respecting augmentation of an image (C, H, W) with labels and weights (H, W).

    A circular shift along azimuth and a mirror in azimuth map the sphere onto itself (the seam
    has no meaning); a shuffle inside a group permutes channels an encoder sees together.
    """
    if shift:
        k = int(rng.integers(image.shape[-1]))
        image, labels, weight = (t.roll(k, dims=-1) for t in (image, labels, weight))
    if flip and rng.random() < 0.5:
        image, labels, weight = (t.flip(-1) for t in (image, labels, weight))
    if channel_shuffle and groups:
        order = [c for g in groups for c in rng.permutation(g).tolist()]
        image = image[order]
    return image, labels, weight


def _epoch(
    model: nn.Module,
    opt: torch.optim.Optimizer,
    scaler: torch.amp.GradScaler,
    data: list[_Prepared],
    groups: list[list[int]],
    p: TrainParams,
    void_id: int,
    device: torch.device,
    rng: np.random.Generator,
    rare: torch.Tensor,
    progress: ProgressFn = no_progress,
) -> float:
    """One pass over every tile of every (augmented) scan; the mean loss per step.

    rare: (K,) bool, the rare classes: a tile whose core holds one is seen ``p.rare_repeat``
    times. ``progress`` gets the fraction of the epoch's batches done after each batch.
    """
    xs, ys, ws = [], [], []
    for d in data:
        image, labels, weight = augment(
            d.image,
            d.labels,
            d.weight,
            rng=rng,
            groups=groups,
            shift=p.shift,
            flip=p.flip,
            channel_shuffle=p.channel_shuffle,
        )
        layout = plan_tiles(image.shape[1], image.shape[2], p.tiles)
        core = core_mask(layout)
        xs.append(cut_tiles(image, layout))
        ys.append(cut_tiles(labels[None].float(), layout)[:, 0].long())
        ws.append(cut_tiles(weight[None], layout)[:, 0] * core)
    x, y, w = torch.cat(xs), torch.cat(ys), torch.cat(ws)
    keep = w.flatten(1).sum(1) > 0  # tiles with nothing to learn cost a forward pass for nothing
    x, y, w = x[keep], y[keep], w[keep]
    items = torch.arange(len(x))
    if p.rare_repeat > 1 and bool(rare.any()):
        has_rare = (rare[y.clamp(0, len(rare) - 1)] & (w > 0)).flatten(1).any(1)
        items = torch.cat([items, *[items[has_rare]] * (p.rare_repeat - 1)])
    order = items[torch.from_numpy(rng.permutation(len(items)))]
    batches = _batches(order, p.batch_size)
    total = 0.0
    for i, idx in enumerate(batches):
        if len(idx) < 2:  # a single tile in the whole epoch: repeat it for batch norm
            idx = idx.repeat(2)
        xb = x[idx].to(device, memory_format=torch.channels_last, non_blocking=True)
        yb, wb = (t[idx].to(device, non_blocking=True) for t in (y, w))
        opt.zero_grad(set_to_none=True)
        with autocast(device, p.amp):
            logits = model(xb)
        loss = training_loss(logits, yb, wb, void_id=void_id, kind=p.loss, dice_share=p.dice_share)
        scaler.scale(loss).backward()
        scaler.step(opt)
        scaler.update()
        value = float(loss.detach())
        total += value
        progress((i + 1) / len(batches), f"batch {i + 1}/{len(batches)}: loss {value:.4f}")
    if p.precise_bn:
        recalibrate_batchnorm(model, x, p.batch_size, device, amp=p.amp)
    return total / max(len(batches), 1)


def _batches(items: torch.Tensor, batch_size: int) -> list[torch.Tensor]:
    """``items`` split into batches of ``batch_size``; a last batch of one joins the one before
    (batch norm needs two samples per batch)."""
    batches = list(items.split(batch_size))
    if len(batches) > 1 and len(batches[-1]) < 2:
        last = batches.pop()
        batches[-1] = torch.cat([batches[-1], last])
    return batches


def recalibrate_batchnorm(
    model: nn.Module, tiles: torch.Tensor, batch_size: int, device: torch.device, *, amp: bool
) -> None:
    """Set every batch-norm layer's running statistics to their average over ``tiles``
    (N, C, h, w) with the current weights ("precise BN").

    The running averages that training keeps mix statistics of older weights; with few steps
    per epoch (one scan, five tiles) evaluation then sees other statistics than training did and
    collapses. One forward pass without gradients fixes that.
    """
    norms = [m for m in model.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)]
    if not norms or len(tiles) < 2:
        return
    momenta = [m.momentum for m in norms]
    for m in norms:
        m.reset_running_stats()
        m.momentum = None  # cumulative average over the batches below
    model.train()
    with torch.no_grad(), autocast(device, amp):
        for chunk in _batches(tiles, batch_size):
            model(chunk.to(device, memory_format=torch.channels_last, non_blocking=True))
    for m, momentum in zip(norms, momenta, strict=True):
        m.momentum = momentum
