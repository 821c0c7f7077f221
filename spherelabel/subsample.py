"""Hybrid subsampling of large labelled clouds (the paper's Semantic3D preprocessing).

Stage 1, stratified sampling: classes holding at most ``rare_frequency`` of the points (1 %) are
*rare*; they share ``rare_budget`` of the target (5 % of 12 M points in the paper), split evenly
and topped up from each other where a class has fewer points than its share; the other points
are sampled uniformly at random into the rest of the target. Stage 2, voxel grid: one random
point per voxel of ``voxel_m`` (1 cm). Voxels are taken per class, so a rare class's points are
never absorbed by a majority class sharing the voxel and the enriched class mix survives.
Unlabelled points (255) are never treated as rare.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from .errors import ConfigError
from .scan import UNLABELLED, Scan


class SubsampleParams(BaseModel):
    """Targets of the hybrid subsampling."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    target_points: int = Field(default=12_000_000, ge=1, description="points after stage 1")
    rare_frequency: float = Field(
        default=0.01, ge=0, lt=1, description="classes with at most this share are rare"
    )
    rare_budget: float = Field(
        default=0.05, ge=0, le=1, description="share of the target reserved for rare classes"
    )
    voxel_m: float | None = Field(default=0.01, gt=0, description="voxel side; None: no stage 2")


@dataclass(frozen=True)
class SubsampleResult:
    """index: (M,) int64 sorted indices of the kept points; rare: the rare class ids;
    stratified: points kept by stage 1 (before the voxel grid)."""

    index: np.ndarray
    rare: list[int]
    stratified: int


def _rare_quota(counts: dict[int, int], budget: int) -> dict[int, int]:
    """Water-filling: an even share per class, what a small class cannot use goes to the rest."""
    quota = {}
    left = budget
    ordered = sorted(counts, key=lambda c: counts[c])
    for i, cls in enumerate(ordered):
        quota[cls] = min(counts[cls], left // (len(ordered) - i))
        left -= quota[cls]
    return quota


def stratified_indices(
    labels: np.ndarray, params: SubsampleParams, rng: np.random.Generator
) -> tuple[np.ndarray, list[int]]:
    """Stage 1 on (N,) uint8 labels: (sorted kept indices (K,) int64, rare class ids)."""
    n = len(labels)
    ids, counts = np.unique(labels, return_counts=True)
    rare_ids = [
        int(c)
        for c, k in zip(ids, counts, strict=True)
        if c != UNLABELLED and k <= params.rare_frequency * n
    ]
    if n <= params.target_points:
        return np.arange(n, dtype=np.int64), rare_ids
    is_rare = np.isin(labels, rare_ids)
    quota = _rare_quota(
        {c: int(k) for c, k in zip(ids, counts, strict=True) if int(c) in rare_ids},
        int(params.rare_budget * params.target_points),
    )
    parts = []
    for cls, take in quota.items():
        members = np.flatnonzero(labels == cls)
        parts.append(rng.choice(members, take, replace=False))
    common = np.flatnonzero(~is_rare)
    rest = params.target_points - sum(quota.values())
    parts.append(common if len(common) <= rest else rng.choice(common, rest, replace=False))
    return np.sort(np.concatenate(parts)).astype(np.int64), rare_ids


def voxel_indices(
    xyz: np.ndarray, voxel: float, rng: np.random.Generator, labels: np.ndarray | None = None
) -> np.ndarray:
    """Sorted indices (M,) int64 of one random point per voxel of (N, 3) ``xyz`` (per label)."""
    if len(xyz) == 0:
        return np.zeros(0, dtype=np.int64)
    cells = np.floor((xyz - xyz.min(axis=0)) / voxel).astype(np.int64)
    extent = cells.max(axis=0) + 1
    layers = 256 if labels is not None else 1
    if float(np.prod(extent.astype(np.float64))) * layers >= 2.0**63:
        raise ConfigError(
            f"voxel grid of {voxel} m over a {np.ptp(xyz, axis=0).max():.0f} m extent is too fine",
            hint="use a larger voxel or split the cloud",
        )
    key = (cells[:, 0] * extent[1] + cells[:, 1]) * extent[2] + cells[:, 2]
    if labels is not None:
        key = key * layers + labels.astype(np.int64)
    order = rng.permutation(len(xyz))
    _, first = np.unique(key[order], return_index=True)
    return np.sort(order[first])


def hybrid_subsample_indices(
    xyz: np.ndarray,
    labels: np.ndarray | None,
    params: SubsampleParams | None = None,
    *,
    seed: int = 0,
) -> SubsampleResult:
    """Both stages on (N, 3) float coordinates and (N,) uint8 labels (None: random + voxel)."""
    params = params or SubsampleParams()
    rng = np.random.default_rng(seed)
    n = len(xyz)
    if labels is not None and len(labels) != n:
        raise ConfigError(f"{len(labels)} labels for {n} points")
    if labels is None:
        keep = min(n, params.target_points)
        first = np.sort(rng.choice(n, keep, replace=False)).astype(np.int64)
        rare: list[int] = []
    else:
        first, rare = stratified_indices(labels, params, rng)
    if params.voxel_m is None:
        return SubsampleResult(index=first, rare=rare, stratified=len(first))
    sub_labels = None if labels is None else labels[first]
    second = voxel_indices(
        np.asarray(xyz, dtype=np.float64)[first], params.voxel_m, rng, sub_labels
    )
    return SubsampleResult(index=first[second], rare=rare, stratified=len(first))


def hybrid_subsample(scan: Scan, params: SubsampleParams | None = None, *, seed: int = 0) -> Scan:
    """The scan reduced by ``hybrid_subsample_indices``, with a note of what was kept."""
    params = params or SubsampleParams()
    result = hybrid_subsample_indices(scan.world_xyz(), scan.labels, params, seed=seed)
    out = scan.subset(result.index)
    voxel = "no voxel grid" if params.voxel_m is None else f"voxel {params.voxel_m:g} m"
    note = (
        f"hybrid subsample: {len(scan)} -> {result.stratified} (stratified, rare classes "
        f"{result.rare}) -> {len(out)} ({voxel})"
    )
    return replace(out, report=replace(out.report, notes=[*out.report.notes, note]))
