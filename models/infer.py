"""Inference: per-member logits on tiles, stitched; the ensemble's pseudo-labels and uncertainty.

Each member reads its own stack from the scan (by channel name), normalises it as in training,
runs on the scan's tiles and is stitched back to (K, H, W) logits. Member probabilities are the
softmax over the non-Void classes (a pixel with a return is never Void); pixels without a return
are Void in every output. ``spherelabel.uncertainty.ensemble_stats`` combines the members: mean of
probabilities by default (mutual information >= 0), mean of logits as in the paper on request.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from contextlib import nullcontext
from dataclasses import replace
from typing import Any

import numpy as np
import torch
from torch import nn

from spherelabel import metrics
from spherelabel.errors import ConfigError
from spherelabel.progress import ProgressFn, no_progress
from spherelabel.uncertainty import Combine, EnsembleStats, ensemble_stats

from .checkpoint import LoadedMember
from .dataset import ScanSample
from .dropout import HeadDropout
from .dropout import mc_rate as dropout_rate
from .inputs import InputSpec
from .losses import void_logits
from .tiling import TileParams, cut_tiles, plan_tiles, stitch


def resolve_device(device: str | torch.device = "auto") -> torch.device:
    """``auto`` -> CUDA when available, else CPU; asking for CUDA without one is a ConfigError."""
    if str(device) == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    dev = torch.device(device)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError("CUDA was requested but no GPU is available", hint="use --device cpu")
    return dev


def prepare_model(model: nn.Module, device: torch.device) -> nn.Module:
    """Eval mode on ``device`` in channels-last layout (faster convolutions on CPU and GPU)."""
    return model.eval().to(device).to(memory_format=torch.channels_last)


def autocast(device: torch.device, enabled: bool = True) -> Any:
    """Mixed precision (float16) on CUDA; a no-op on CPU."""
    if enabled and device.type == "cuda":
        return torch.autocast("cuda", dtype=torch.float16)
    return nullcontext()


@torch.inference_mode()
def member_logits(
    model: nn.Module,
    image: np.ndarray,
    tiles: TileParams,
    *,
    device: torch.device,
    batch_size: int | None = None,
    amp: bool = True,
) -> torch.Tensor:
    """(K, H, W) float32 CPU logits of one normalised (C, H, W) float32 image, tiled and stitched.

    batch_size: tiles per forward pass (None = all tiles of the scan at once).
    """
    h, w = image.shape[1:]
    layout = plan_tiles(h, w, tiles)
    batch = cut_tiles(torch.from_numpy(image), layout)
    step = batch_size or layout.n_tiles
    outs = []
    for chunk in batch.split(step):
        x = chunk.to(device=device, memory_format=torch.channels_last, non_blocking=True)
        with autocast(device, amp):
            outs.append(model(x).float().cpu())
    return stitch(torch.cat(outs), layout)[0]


def member_probs(logits: torch.Tensor, void_id: int) -> torch.Tensor:
    """(K, H, W) softmax over the non-Void classes (class ``void_id`` has probability 0)."""
    return torch.softmax(void_logits(logits[None], void_id)[0], dim=0)


def predict_labels(logits: torch.Tensor, void: np.ndarray, void_id: int) -> np.ndarray:
    """(H, W) uint8 argmax over non-Void classes; ``void_id`` where ``void`` (H, W) bool."""
    pred = void_logits(logits[None], void_id)[0].argmax(dim=0).numpy().astype(np.uint8)
    pred[void] = void_id
    return pred


def check_members(members: Sequence[LoadedMember]) -> None:
    """Members of one ensemble must share the class schema (ids and names)."""
    if not members:
        raise ConfigError("an ensemble needs at least one member")
    first = members[0].meta.class_schema
    for m in members[1:]:
        schema = m.meta.class_schema
        if schema.names != first.names or schema.void != first.void:
            raise ConfigError(
                f"member {m.name} has classes {schema.names}, {members[0].name} has {first.names}",
                path=m.path,
                hint="train all members of an ensemble with the same class schema",
            )


def tta_views(n: int, width: int) -> list[tuple[int, bool]]:
    """``n`` test-time views of a (…, W) spherical image as (azimuth roll, mirror) pairs: the
    image itself, its mirror, then the same two rolled by ``width / ceil(n / 2)`` columns per
    step. Both map the sphere onto itself (the azimuth seam has no meaning), so a network that
    learnt the scene, not the seam, answers the same; where views disagree it is unsure."""
    if n < 1:
        raise ConfigError(f"test-time views must be >= 1, got {n}")
    steps = math.ceil(n / 2)
    return [((i // 2) * width // steps, i % 2 == 1) for i in range(n)]


def _view(image: np.ndarray, roll: int, flip: bool) -> np.ndarray:
    out = np.roll(image, roll, axis=-1) if roll else image
    return np.ascontiguousarray(out[..., ::-1]) if flip else np.ascontiguousarray(out)


def _unview(z: torch.Tensor, roll: int, flip: bool) -> torch.Tensor:
    if flip:
        z = z.flip(-1)
    return z.roll(-roll, dims=-1) if roll else z


def predict_sample(
    members: Sequence[LoadedMember],
    sample: ScanSample,
    *,
    device: torch.device,
    combine: Combine = "mean_prob",
    batch_size: int | None = None,
    views: int = 1,
    mc_samples: int = 1,
    mc_rate: float | None = None,
    progress: ProgressFn = no_progress,
) -> EnsembleStats:
    """The ensemble's outputs for one scan (pseudo-label, confidence, entropies, MI, members).

    views: test-time views per member (``tta_views``); mc_samples: stochastic passes per view with
    dropout before the head (MC-dropout, rate ``mc_rate`` or the member's own, ``dropout.mc_rate``;
    1 = deterministic). Every (member, view, sample) triple counts as one member of the ensemble,
    so the mutual information also measures disagreement across views and dropout samples;
    ``member_labels`` stays one map per member (the argmax of its mean over them).
    A member trained with validation scans divides its logits by the temperature fitted on them
    (``metrics["temperature"]``, 1 otherwise): calibrated confidence, the same labels.
    """
    check_members(members)
    if mc_samples < 1:
        raise ConfigError(f"MC-dropout samples must be >= 1, got {mc_samples}")
    void_id = _void_id(members[0])
    probs, logits = [], []
    plan = [view for view in tta_views(views, sample.shape[1]) for _ in range(mc_samples)]
    for i, m in enumerate(members):
        image = m.meta.inputs.normalise(sample.select(m.meta.inputs.channels), sample.void)
        temperature = float(m.meta.metrics.get("temperature", 1.0))
        dropout = None
        if mc_samples > 1:
            dropout = HeadDropout(m.model, dropout_rate(m.meta.train, mc_rate))
            dropout.sampling = True
        try:
            for roll, flip in plan:
                z = member_logits(
                    m.model,
                    _view(image, roll, flip),
                    m.meta.tiles,
                    device=device,
                    batch_size=batch_size,
                )
                z = _unview(z, roll, flip) / temperature
                probs.append(member_probs(z, void_id).numpy())
                if combine == "mean_logit":
                    logits.append(void_logits(z[None], void_id)[0].numpy())
        finally:
            if dropout is not None:
                dropout.remove()
        progress((i + 1) / len(members), f"member {m.name}")
    stats = ensemble_stats(
        np.stack(probs),
        sample.void,
        combine=combine,
        member_logits=np.stack(logits) if logits else None,
        void_class=void_id,
    )
    if len(plan) == 1:
        return stats
    per_member = np.stack(probs).reshape(len(members), len(plan), *probs[0].shape).mean(axis=1)
    labels = per_member.argmax(axis=1).astype(np.uint8)
    labels[:, sample.void] = void_id
    return replace(stats, member_labels=labels)


def _void_id(member: LoadedMember) -> int:
    void = member.meta.class_schema.void
    if void is None:
        raise ConfigError(f"member {member.name}'s class schema has no Void class")
    return void


def evaluate(
    model: nn.Module,
    inputs: InputSpec,
    tiles: TileParams,
    samples: Sequence[ScanSample],
    *,
    num_classes: int,
    void_id: int,
    device: torch.device,
    batch_size: int | None = None,
    probs: list[np.ndarray] | None = None,
) -> dict[str, Any]:
    """Scores of one member over labelled samples, on pixels with a return (metrics.summary).

    Only labelled pixels count (255 ignored); Void pixels are left out because they are Void by
    construction, so ``miou_no_void`` is the score that says how well the member learnt.
    probs: if given, each labelled sample's (K, H, W) float16 member probabilities are appended
    (what an ensemble needs to be scored on these samples without running the member again).
    """
    model.eval()
    cm = np.zeros((num_classes, num_classes), dtype=np.int64)
    for s in samples:
        if s.labels is None:
            continue
        image = inputs.normalise(s.select(inputs.channels), s.void)
        z = member_logits(model, image, tiles, device=device, batch_size=batch_size)
        if probs is not None:
            probs.append(member_probs(z, void_id).numpy().astype(np.float16))
        pred = predict_labels(z, s.void, void_id)
        cm += metrics.confusion_matrix(pred, s.labels, num_classes, mask=~s.void)
    return metrics.summary(cm, void_class=void_id)
