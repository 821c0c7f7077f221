"""What the measurement runners (``simulate``, ``ablate``) share: data, ensembles, scores.

- ``synthetic_samples``: labelled synthetic scans (``spherelabel.synthetic``) projected, featurised
  and mapped in memory with the core pipeline, as ``ScanSample``s holding the stacks asked for;
- ``train_ensemble``: every member trained (or fine-tuned, warm-started from a folder of earlier
  checkpoints) on the same scans, one seed per member, one checkpoint file per member
  (``<i>_<member>.pt``: the same architecture may appear twice, as a seed ensemble);
- ``evaluate_ensemble``: pooled scores of the ensemble on held-out labelled scans.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from models.checkpoint import LoadedMember
from models.dataset import ScanSample, sample_from_cube
from models.infer import predict_sample
from models.registry import get_member_spec
from models.train import EpochReport, TrainParams, train_member
from spherelabel import metrics
from spherelabel.errors import ConfigError
from spherelabel.progress import ProgressFn, no_progress
from spherelabel.schemas import ClassSchema
from spherelabel.uncertainty import EnsembleStats

LogFn = Callable[[str], None]


def quiet(_: str) -> None:
    return None


def synthetic_samples(
    preset: str,
    seeds: Sequence[int],
    *,
    step_deg: float,
    stacks: Sequence[str],
    progress: ProgressFn = no_progress,
) -> list[ScanSample]:
    """One labelled sample per seed on a ``step_deg`` grid (zenith 45–180°).

    Beams are 10 % finer than pixels in azimuth (about 1.1 returns per pixel, as a real TLS), and
    features use the adaptive radius (coarse grids have sparse points).
    """
    from spherelabel.features import FeatureParams, compute_features
    from spherelabel.maps import build_cube, label_mask
    from spherelabel.projection import GridParams, project
    from spherelabel.synthetic import SynthParams, generate_scan

    grid = GridParams(step_v_deg=step_deg, step_h_deg=step_deg)
    synth = SynthParams(step_v_deg=step_deg, step_h_deg=step_deg * 0.9)
    fparams = FeatureParams(adaptive=True)
    samples = []
    for k, seed in enumerate(seeds):
        scan = generate_scan(preset, int(seed), synth)
        xyz = scan.scanner_xyz()
        projection = project(xyz, grid)
        cube = build_cube(scan, projection, compute_features(xyz, fparams), list(stacks))
        assert scan.labels is not None
        samples.append(sample_from_cube(scan.name, cube, label_mask(projection, scan.labels)))
        progress((k + 1) / len(seeds), f"synthetic scan {scan.name}")
    return samples


@dataclass
class Ensemble:
    """Trained members with their checkpoint files and what training cost."""

    members: list[LoadedMember]
    files: list[Path]
    train_s: float
    epochs: list[int] = field(default_factory=list)

    @property
    def parameters(self) -> int:
        return sum(sum(p.numel() for p in m.model.parameters()) for m in self.members)


def member_list(names: Sequence[str]) -> list[str]:
    """Checked member names; a name may repeat (a seed ensemble: member i trains with seed + i)."""
    if not names:
        raise ConfigError("no ensemble member named")
    for name in names:
        get_member_spec(name)
    return list(names)


def member_file(folder: Path, index: int, name: str) -> Path:
    return folder / f"{index}_{name}.pt"


def train_ensemble(
    names: Sequence[str],
    train: Sequence[ScanSample],
    val: Sequence[ScanSample],
    *,
    schema: ClassSchema,
    stack: str,
    params: TrainParams,
    out_dir: Path,
    init_dir: Path | None = None,
    log: LogFn = quiet,
) -> Ensemble:
    """Train member ``i`` with seed ``params.seed + i`` into ``out_dir/<i>_<name>.pt``; with
    ``init_dir``, warm start each from ``init_dir/<i>_<name>.pt`` (fine-tuning)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    members, files, epochs = [], [], []
    t0 = time.perf_counter()
    for i, name in enumerate(names):

        def show(r: EpochReport, name: str = name) -> None:
            log(f"{name} epoch {r.epoch}: loss {r.train_loss:.4f} ({r.seconds:.1f} s)")

        path = member_file(out_dir, i, name)
        result = train_member(
            name,
            train,
            val,
            schema=schema,
            stack=stack,
            params=params.model_copy(update={"seed": params.seed + i}),
            init_from=None if init_dir is None else member_file(init_dir, i, name),
            out=path,
            on_epoch=show,
        )
        members.append(LoadedMember(result.model, result.meta, path))
        files.append(path)
        epochs.append(len(result.history))
    return Ensemble(members, files, time.perf_counter() - t0, epochs)


def predict_all(
    ensemble: Ensemble,
    samples: Sequence[ScanSample],
    *,
    device: torch.device,
    views: int = 1,
    mc_samples: int = 1,
) -> tuple[list[EnsembleStats], float]:
    """The ensemble's outputs on each sample (``views`` test-time views and ``mc_samples``
    MC-dropout passes per member) and the median seconds per scan."""
    stats, times = [], []
    for s in samples:
        t0 = time.perf_counter()
        stats.append(
            predict_sample(ensemble.members, s, device=device, views=views, mc_samples=mc_samples)
        )
        times.append(time.perf_counter() - t0)
    return stats, float(np.median(times)) if times else 0.0


def score_predictions(
    stats: Sequence[EnsembleStats], samples: Sequence[ScanSample], schema: ClassSchema
) -> dict[str, Any]:
    """Pooled scores over the samples' labelled pixels (255 ignored), as ``spherelabel evaluate``.

    Segmentation scores count Void pixels too (the paper's tables: mIoU with Void, and
    ``miou_no_void``, ``oacc_no_void``); AUPRC of mutual information and entropy against the error
    mask, the mean mutual information, the error rate (the AUPRC of a chance detector) and the ECE
    of the ensemble confidence are over labelled pixels with a return.
    """
    k, void = schema.num_classes, schema.void
    cm = np.zeros((k, k), dtype=np.int64)
    mi, ent, errs, conf = [], [], [], []
    for st, s in zip(stats, samples, strict=True):
        if s.labels is None:
            continue
        cm += metrics.confusion_matrix(st.pseudo_label, s.labels, k)
        errors, valid = metrics.error_mask(st.pseudo_label, s.labels)
        keep = valid & ~s.void
        if void is not None:
            keep &= s.labels != void
        mi.append(st.mutual_info[keep])
        ent.append(st.entropy[keep])
        conf.append(st.confidence[keep])
        errs.append(errors[keep])
    out = metrics.summary(cm, void_class=void)
    err = np.concatenate(errs) if errs else np.zeros(0, bool)
    for key, parts in (("mi", mi), ("entropy", ent)):
        values = np.concatenate(parts) if parts else np.zeros(0, np.float32)
        ap = metrics.auprc(values, err) if err.any() else float("nan")
        out[f"auprc_{key}"] = None if np.isnan(ap) else float(ap)
    out["mean_mi"] = float(np.concatenate(mi).mean()) if mi and err.size else None
    out["error_rate"] = float(err.mean()) if err.size else None
    out["ece"] = metrics.calibration(np.concatenate(conf), ~err).ece if err.size else None
    return out


def evaluate_ensemble(
    ensemble: Ensemble,
    samples: Sequence[ScanSample],
    *,
    schema: ClassSchema,
    device: torch.device,
) -> dict[str, Any]:
    """``score_predictions`` of the ensemble on ``samples`` plus ``infer_s_per_scan``."""
    stats, seconds = predict_all(ensemble, samples, device=device)
    scores = score_predictions(stats, samples, schema)
    scores["infer_s_per_scan"] = seconds
    return scores
