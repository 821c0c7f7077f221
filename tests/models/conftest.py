"""Fixtures of the models tests: one torch thread, small synthetic scan images."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from models.dataset import ScanSample
from spherelabel.schemas import ClassSchema, load_schema


@pytest.fixture(autouse=True, scope="session")
def _one_thread() -> None:
    torch.set_num_threads(1)


@pytest.fixture(scope="session")
def schema() -> ClassSchema:
    return load_schema("mangrove3d")


IRZ = ["intensity", "range", "z_inv"]
N3 = ["n3_r", "n3_g", "n3_b"]
CAP = ["curvature", "linearity", "planarity"]


def toy_scan(name: str, seed: int, h: int = 48, w: int = 192, noise: float = 0.15) -> ScanSample:
    """A small scan image whose classes the IRZ/N3/CAP channels reveal, with noise.

    Ground in the lower rows, vertical stems at random azimuths, canopy above, roots at stem
    feet, a few objects, and a no-return patch of sky (Void). Column 0 continues column W-1.
    """
    rng = np.random.default_rng(seed)
    rows = np.arange(h)[:, None] * np.ones((1, w))
    labels = np.full((h, w), 3, np.uint8)  # canopy
    ground = rows > 0.7 * h + 2 * np.sin(np.arange(w) / w * 2 * np.pi)[None]
    labels[ground] = 1
    for c in rng.choice(w, 6, replace=False):
        cols = np.arange(c - 2, c + 3) % w
        labels[int(0.3 * h) :, cols] = np.where(ground[int(0.3 * h) :, cols], 4, 2)
    r0, c0 = rng.integers(0, h // 4), rng.integers(w)
    labels[r0 : r0 + 6, (np.arange(c0, c0 + 12)) % w] = 5
    void = np.zeros((h, w), bool)
    void[:3, : w // 3] = True
    labels[void] = 0
    base = {
        1: [0.2, 0.9, 0.1, 0.5, 0.5, 0.9, 0.1, 0.1, 0.9],
        2: [0.7, 0.4, 0.5, 0.9, 0.2, 0.3, 0.1, 0.9, 0.1],
        3: [0.5, 0.6, 0.8, 0.3, 0.8, 0.4, 0.8, 0.2, 0.2],
        4: [0.6, 0.7, 0.2, 0.7, 0.4, 0.8, 0.5, 0.5, 0.4],
        5: [0.9, 0.2, 0.6, 0.1, 0.1, 0.1, 0.1, 0.1, 0.9],
    }
    cube = np.zeros((9, h, w), np.float32)
    for cls, values in base.items():
        cube[:, labels == cls] = np.asarray(values, np.float32)[:, None]
    cube += rng.normal(0, noise, cube.shape).astype(np.float32)
    cube[:, void] = 0.0
    return ScanSample(
        name=name,
        cube=cube,
        channels=IRZ + N3 + CAP,
        void=void,
        labels=labels,
        grid={"step_v_deg": 1.0, "step_h_deg": 360.0 / w},
    )
