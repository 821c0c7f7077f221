"""Seed labels for the demo: a few ground-truth patches per class, the way a person starts a scan.

A labelling demo must not hand the annotator a finished mask. Each synthetic scan keeps its ground
truth (the ingest stores it as the ``ground_truth`` layer, the viewer colours by it, evaluation
scores against it), while its *current* labels become a sparse seed: ``patches`` square patches
per class, each cut to the pixels of that class (as a careful brush stroke would be), Void where
the pixel has no return. Deterministic for a given scan name.
"""

from __future__ import annotations

import hashlib

import numpy as np

from spherelabel.oracle import empty_labels
from spherelabel.scan import UNLABELLED


def seed_mask(
    truth: np.ndarray,
    void: np.ndarray,
    *,
    void_id: int,
    name: str,
    patches: int = 4,
    side: int = 9,
) -> np.ndarray:
    """(H, W) uint8 seed labels from ``truth``.

    truth: (H, W) uint8 ground truth (255 = unknown, ``void_id`` where no return).
    void: (H, W) bool, True where the pixel has no return.
    Returns 255 where not seeded, ``void_id`` on Void, else the class of ``truth``; at most
    ``patches`` patches of ``side`` × ``side`` pixels per class present (columns wrap at the seam).
    """
    rng = np.random.default_rng(int.from_bytes(hashlib.sha256(name.encode()).digest()[:8], "big"))
    labels = empty_labels(void, void_id)
    h, w = truth.shape
    known = ~void & (truth != UNLABELLED)
    for cls in np.unique(truth[known]):
        if int(cls) == void_id:
            continue
        where = known & (truth == cls)
        centres = np.flatnonzero(where)
        for centre in rng.choice(centres, size=min(patches, len(centres)), replace=False):
            r, c = divmod(int(centre), w)
            rows = slice(max(0, r - side // 2), min(h, r - side // 2 + side))
            cols = np.arange(c - side // 2, c - side // 2 + side) % w
            block = np.zeros((h, w), dtype=bool)
            block[rows, cols] = True
            labels[block & where] = cls
    return labels


def seeded_pixels(labels: np.ndarray, void: np.ndarray) -> int:
    """Labelled pixels with a return (what a seed costs a person)."""
    return int(np.count_nonzero((labels != UNLABELLED) & ~void))
