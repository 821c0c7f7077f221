"""A model version's members loaded from blob storage, and the ensemble scored on labelled scans.

A model version row lists its members as ``{name, arch, encoder, stack, weights_sha256, ...}``;
the weights blob is a self-describing member checkpoint (``models.checkpoint``), so loading needs
nothing else. The last loaded version is kept per process: a predict job after a training, or
several predict jobs in a row, load it once.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import sqlalchemy as sa
from sqlalchemy.orm import Session

from models.dataset import ScanSample
from server.db import ModelStatus, ModelVersion
from server.storage import Storage
from spherelabel import metrics
from spherelabel.progress import ProgressFn, no_progress, scaled
from spherelabel.schemas import ClassSchema

from .jobrun import JobFailed

if TYPE_CHECKING:
    from models.checkpoint import LoadedMember

_cache: dict[tuple[str, ...], list[Any]] = {}


def active_version(session: Session, project_id: int) -> ModelVersion | None:
    return session.scalar(
        sa.select(ModelVersion).where(
            ModelVersion.project_id == project_id, ModelVersion.status == ModelStatus.active
        )
    )


def load_members(storage: Storage, version: ModelVersion, device: str) -> list[LoadedMember]:
    """The version's members on ``device`` (eval mode); JobFailed if a weights blob is gone."""
    from models.checkpoint import load_checkpoint
    from models.infer import resolve_device

    shas = tuple(str(m.get("weights_sha256", "")) for m in version.members) + (device,)
    if shas in _cache:
        return list(_cache[shas])
    if not version.members:
        raise JobFailed(f"model version {version.version} has no members")
    dev = resolve_device(device)
    loaded = []
    for m in version.members:
        sha = str(m.get("weights_sha256", ""))
        if not sha or not storage.exists(sha):
            raise JobFailed(f"model version {version.version}: weights of {m.get('name')} missing")
        loaded.append(load_checkpoint(storage.path(sha), device=dev))
    _cache.clear()
    _cache[shas] = loaded
    return list(loaded)


def predict(
    members: Sequence[LoadedMember],
    sample: ScanSample,
    device: str,
    progress: ProgressFn = no_progress,
) -> Any:
    """``models.infer.predict_sample`` on ``device`` (an EnsembleStats)."""
    from models.infer import predict_sample, resolve_device

    return predict_sample(members, sample, device=resolve_device(device), progress=progress)


def score(
    members: Sequence[LoadedMember],
    samples: Sequence[ScanSample],
    device: str,
    progress: ProgressFn = no_progress,
) -> dict[str, Any]:
    """Pooled scores of the ensemble's pseudo-labels against the samples' labels, on pixels with
    a point (``metrics.summary``; ``miou_no_void`` is what promotion compares), plus the AUPRC
    of mutual information for finding the errors."""
    labelled = [s for s in samples if s.labels is not None]
    stats = (
        predict(members, s, device, scaled(progress, i / len(labelled), (i + 1) / len(labelled)))
        for i, s in enumerate(labelled)
    )
    return score_stats(members[0].meta.class_schema, labelled, stats)


def score_probs(
    schema: ClassSchema, samples: Sequence[ScanSample], probs: Sequence[Sequence[np.ndarray]]
) -> dict[str, Any]:
    """``score`` from stored member probabilities: ``probs[i][m]`` is member m's (K, H, W)
    probabilities on ``samples[i]`` (labelled), as training's validation left them."""
    from spherelabel.uncertainty import ensemble_stats

    void = 0 if schema.void is None else schema.void
    stats = (
        ensemble_stats(np.stack([p.astype(np.float32) for p in member]), s.void, void_class=void)
        for s, member in zip(samples, probs, strict=True)
    )
    return score_stats(schema, samples, stats)


def score_stats(
    schema: ClassSchema, samples: Sequence[ScanSample], stats: Iterable[Any]
) -> dict[str, Any]:
    """The scores of ``score`` from one EnsembleStats per labelled sample."""
    k = schema.num_classes
    cm = np.zeros((k, k), dtype=np.int64)
    mi_parts, err_parts = [], []
    per_scan: dict[str, Any] = {}
    for s, st in zip(samples, stats, strict=True):
        assert s.labels is not None
        one = metrics.confusion_matrix(st.pseudo_label, s.labels, k, mask=~s.void)
        cm += one
        per_scan[s.name] = metrics.summary(one, void_class=schema.void).get("miou_no_void")
        errors, valid = metrics.error_mask(st.pseudo_label, s.labels)
        keep = valid & ~s.void
        if schema.void is not None:
            keep &= s.labels != schema.void
        mi_parts.append(st.mutual_info[keep])
        err_parts.append(errors[keep])
    out = metrics.summary(cm, void_class=schema.void)
    out.pop("confusion", None)
    out["scans"] = per_scan
    if err_parts:
        value = metrics.auprc(np.concatenate(mi_parts), np.concatenate(err_parts))
        out["auprc_mi"] = None if np.isnan(value) else float(value)
    return out
