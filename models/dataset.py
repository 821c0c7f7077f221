"""Scans for training and inference, read from the folders ``spherelabel project`` writes.

A sample is one scan image: every channel of its feature cube (members pick their stack by channel
name), the Void map from the density map, and optionally labels with where they came from. Labels
are the projected folder's ``labels.png`` or a mask PNG of a ``--masks`` folder (uint8 class ids,
255 = not labelled). Pseudo-labels of ``spherelabel predict`` (``--pseudo``) fill the pixels no
human labelled, carrying the ensemble's confidence so the loss can weigh them down.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from spherelabel.errors import ConfigError, LabelError
from spherelabel.projected import projected_folders as scan_folders
from spherelabel.render import read_png
from spherelabel.scan import UNLABELLED

LABELS_PNG = "labels.png"
PSEUDO_PNG = "pseudo_label.png"
CONFIDENCE_NPY = "confidence.npy"


@dataclass
class ScanSample:
    """One projected scan.

    Attributes:
        name: scan name (its folder name).
        cube: (C, H, W) float32 feature channels, as projected (not normalised).
        channels: the C channel names.
        void: (H, W) bool, True where the pixel has no return (density 0).
        labels: (H, W) uint8 class ids (255 = not labelled) or None.
        verified: (H, W) bool, True where the label is a human's; None = all labels are.
        confidence: (H, W) float32 confidence of the pseudo-labels (where not verified) or None.
        grid: the grid parameters from the manifest.
        manifest: the cube's manifest.
    """

    name: str
    cube: np.ndarray
    channels: list[str]
    void: np.ndarray
    labels: np.ndarray | None = None
    verified: np.ndarray | None = None
    confidence: np.ndarray | None = None
    grid: dict[str, Any] = field(default_factory=dict)
    manifest: dict[str, Any] = field(default_factory=dict)

    @property
    def shape(self) -> tuple[int, int]:
        return int(self.cube.shape[1]), int(self.cube.shape[2])

    @property
    def label_version(self) -> str:
        """Content hash of the labels (and which are verified): names the label version used."""
        if self.labels is None:
            return ""
        h = hashlib.sha256(np.ascontiguousarray(self.labels).tobytes())
        if self.verified is not None:
            h.update(np.packbits(self.verified).tobytes())
        return h.hexdigest()[:16]

    def select(self, channels: list[str]) -> np.ndarray:
        """(len(channels), H, W) float32 channels by name (ConfigError naming the missing ones)."""
        missing = [c for c in channels if c not in self.channels]
        if missing:
            raise ConfigError(
                f"scan {self.name} lacks channel(s) {', '.join(missing)}",
                hint="project it again with the stack the model was trained on (--stack)",
            )
        index = [self.channels.index(c) for c in channels]
        return np.ascontiguousarray(self.cube[index], dtype=np.float32)


def read_mask(path: Path, shape: tuple[int, int]) -> np.ndarray:
    """(H, W) uint8 class-id mask from a PNG, checked against the scan's grid shape."""
    mask = read_png(path)
    if mask.ndim != 2:
        raise LabelError("a label mask must be a single-channel PNG of class ids", path=path)
    if mask.shape != shape:
        raise LabelError(f"mask is {mask.shape}, the scan grid is {shape}", path=path)
    return mask.astype(np.uint8, copy=False)


def find_mask(name: str, masks_dir: Path) -> Path | None:
    """The mask of scan ``name`` in a masks folder: ``name.png`` or ``name/labels.png``."""
    for candidate in (masks_dir / f"{name}.png", masks_dir / name / LABELS_PNG):
        if candidate.is_file():
            return candidate
    return None


def load_sample(
    folder: str | Path,
    *,
    masks_dir: str | Path | None = None,
    pseudo_dir: str | Path | None = None,
) -> ScanSample:
    """Read one projected folder with its labels and pseudo-labels (if asked).

    Labels come from ``masks_dir`` when given (a scan without a mask there has none), else from
    the folder's own ``labels.png``.
    """
    from spherelabel.projected import load_projected

    folder = Path(folder)
    projected = load_projected(folder)
    sample = sample_from_cube(folder.name, projected.cube)
    sample.void = np.asarray(projected.density) <= 0
    if masks_dir is not None:
        mask_path = find_mask(folder.name, Path(masks_dir))
        if mask_path is not None:
            sample.labels = read_mask(mask_path, sample.shape)
    elif projected.labels is not None:
        sample.labels = np.asarray(projected.labels, dtype=np.uint8)
    if pseudo_dir is not None:
        _add_pseudo(sample, Path(pseudo_dir) / folder.name)
    return sample


def _add_pseudo(sample: ScanSample, pred_dir: Path) -> None:
    """Fill unlabelled pixels with ``spherelabel predict`` pseudo-labels and their confidence."""
    png, conf = pred_dir / PSEUDO_PNG, pred_dir / CONFIDENCE_NPY
    if not png.is_file() or not conf.is_file():
        return
    pseudo = read_mask(png, sample.shape)
    confidence = np.load(conf).astype(np.float32)
    if confidence.shape != sample.shape:
        raise LabelError(f"confidence is {confidence.shape}, grid is {sample.shape}", path=conf)
    human = np.full(sample.shape, UNLABELLED, np.uint8) if sample.labels is None else sample.labels
    verified = human != UNLABELLED
    sample.labels = np.where(verified, human, pseudo).astype(np.uint8)
    sample.verified = verified
    sample.confidence = np.where(verified, 1.0, confidence).astype(np.float32)


def load_samples(
    data_dir: str | Path,
    *,
    masks_dir: str | Path | None = None,
    pseudo_dir: str | Path | None = None,
    require_labels: bool = False,
) -> list[ScanSample]:
    """Every projected scan under ``data_dir``; with ``require_labels`` only the labelled ones
    (ConfigError when none is)."""
    samples = [
        load_sample(f, masks_dir=masks_dir, pseudo_dir=pseudo_dir) for f in scan_folders(data_dir)
    ]
    if require_labels:
        samples = [s for s in samples if s.labels is not None]
        if not samples:
            raise LabelError(
                "no projected scan has labels",
                path=data_dir,
                hint="project labelled scans or pass --masks DIR with <scan>.png masks",
            )
    return samples


def split_samples(
    samples: list[ScanSample], val_fraction: float, *, seed: int = 0
) -> tuple[list[ScanSample], list[ScanSample]]:
    """(train, val) by whole scans; at least one training scan, and one validation scan when
    ``val_fraction > 0`` and there are two scans or more."""
    if not 0 <= val_fraction < 1:
        raise ConfigError(f"validation fraction {val_fraction} is not in [0, 1)")
    n = len(samples)
    n_val = min(max(round(n * val_fraction), 1 if val_fraction > 0 else 0), n - 1) if n > 1 else 0
    order = np.random.default_rng(seed).permutation(n)
    val_idx = set(order[:n_val].tolist())
    train = [s for i, s in enumerate(samples) if i not in val_idx]
    val = [s for i, s in enumerate(samples) if i in val_idx]
    return train, val


def sample_from_cube(name: str, cube: Any, labels: np.ndarray | None = None) -> ScanSample:
    """A sample from an in-memory ``spherelabel.maps.FeatureCube`` (benchmarks, tests)."""
    return ScanSample(
        name=name,
        cube=np.asarray(cube.data, dtype=np.float32),
        channels=list(cube.channels),
        void=~np.asarray(cube.valid, dtype=bool),
        labels=None if labels is None else np.asarray(labels, dtype=np.uint8),
        grid=dict(cube.manifest.get("grid", {})),
        manifest=dict(cube.manifest),
    )
