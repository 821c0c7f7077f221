"""Seed labels of the demo: a few patches per class, faithful to the ground truth, never Void."""

from __future__ import annotations

import numpy as np

from app.demo_seeds import seed_mask, seeded_pixels
from spherelabel.scan import UNLABELLED


def _truth() -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(3)
    truth = np.repeat(np.arange(1, 6, dtype=np.uint8), 24)[None, :].repeat(60, axis=0)
    void = rng.random(truth.shape) < 0.2
    truth[void] = 0
    return truth, void


def test_seeds_follow_the_truth_per_class() -> None:
    truth, void = _truth()
    seeds = seed_mask(truth, void, void_id=0, name="scan", patches=3, side=5)
    labelled = (seeds != UNLABELLED) & ~void
    assert np.array_equal(seeds[labelled], truth[labelled])
    assert set(np.unique(seeds[labelled])) == {1, 2, 3, 4, 5}
    assert np.all(seeds[void] == 0)
    assert 0 < seeded_pixels(seeds, void) <= 5 * 3 * 25
    assert seeded_pixels(seeds, void) < 0.2 * np.count_nonzero(~void)


def test_seeds_are_deterministic_per_name() -> None:
    truth, void = _truth()
    a = seed_mask(truth, void, void_id=0, name="a")
    assert np.array_equal(a, seed_mask(truth, void, void_id=0, name="a"))
    assert not np.array_equal(a, seed_mask(truth, void, void_id=0, name="b"))


def test_patches_wrap_around_the_azimuth_seam() -> None:
    truth = np.ones((9, 40), dtype=np.uint8)
    void = np.zeros(truth.shape, dtype=bool)
    truth[:, 2:38] = 0
    void[:, 2:38] = True  # class 1 only at the two edges: a patch there must wrap
    seeds = seed_mask(truth, void, void_id=0, name="seam", patches=1, side=5)
    assert np.count_nonzero(seeds[:, :2] == 1) and np.count_nonzero(seeds[:, 38:] == 1)
