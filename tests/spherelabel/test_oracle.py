"""The simulated annotator: strategies pick within budget, the oracle writes ground truth."""

from __future__ import annotations

import numpy as np
import pytest

from spherelabel.oracle import (
    STRATEGIES,
    OracleParams,
    PoolScan,
    annotate,
    empty_labels,
    random_blocks,
    seed_labels,
    select,
)
from spherelabel.review import ReviewParams
from spherelabel.scan import UNLABELLED
from spherelabel.uncertainty import EnsembleStats, ensemble_stats

H, W, K = 40, 120, 5


def _scan(name: str, seed: int) -> tuple[PoolScan, EnsembleStats]:
    """A scan whose members disagree confidently in block A (high MI, entropy ~log 3) and are all
    uniform in block B (entropy log 4, no MI); elsewhere they agree with the truth."""
    rng = np.random.default_rng(seed)
    truth = rng.integers(1, K, (H, W)).astype(np.uint8)
    void = np.zeros((H, W), bool)
    void[:4, :30] = True
    truth[void] = 0
    truth[30:, 100:] = UNLABELLED  # unknown ground truth: never annotatable
    probs = np.full((3, K, H, W), 0.01, np.float32)
    for m in range(3):
        probs[m, truth.clip(0, K - 1), np.arange(H)[:, None], np.arange(W)[None]] = 0.97
    probs[:, :, 10:20, 10:30] = 0.01
    for m in range(3):
        probs[m, 1 + m, 10:20, 10:30] = 0.97  # A: each member sure of another class
    probs[:, 1:, 22:32, 60:80] = 1 / 4  # B: every member uniform over the 4 classes
    probs[:, 0, 22:32, 60:80] = 0.0
    probs /= probs.sum(axis=1, keepdims=True)
    stats = ensemble_stats(probs, void)
    return PoolScan(name, truth, void, empty_labels(void, 0)), stats


@pytest.fixture()
def pool() -> tuple[list[PoolScan], list[EnsembleStats]]:
    scans, stats = zip(*(_scan(f"s{i}", i) for i in range(2)), strict=True)
    return list(scans), list(stats)


PARAMS = OracleParams(review=ReviewParams(min_area=8, top_fraction=0.05))


def _cubes(scans: list[PoolScan]) -> list[np.ndarray]:
    """A one-channel feature cube per scan: its ground truth (superpixels follow the classes)."""
    return [s.truth[None].astype(np.float32) for s in scans]


@pytest.mark.parametrize("strategy", STRATEGIES)
@pytest.mark.parametrize("budget", [37, 300, 100_000])
def test_picks_stay_within_budget_on_annotatable_pixels(
    pool: tuple[list[PoolScan], list[EnsembleStats]], strategy: str, budget: int
) -> None:
    scans, stats = pool
    picks = select(
        strategy,
        scans,
        stats,
        budget,
        params=PARAMS,
        cubes=_cubes(scans),
        rng=np.random.default_rng(0),
    )
    total = sum(int(p.sum()) for p in picks)
    assert 0 < total <= budget
    for scan, pick in zip(scans, picks, strict=True):
        assert not (pick & ~scan.annotatable()).any()
    if budget < 300:
        assert total == budget  # enough candidates: the budget is spent exactly


@pytest.mark.parametrize("strategy", STRATEGIES)
def test_oracle_only_writes_ground_truth(
    pool: tuple[list[PoolScan], list[EnsembleStats]], strategy: str
) -> None:
    scans, stats = pool
    rng = np.random.default_rng(1)
    for _ in range(3):
        before = [s.labels.copy() for s in scans]
        picks = select(strategy, scans, stats, 250, params=PARAMS, cubes=_cubes(scans), rng=rng)
        done = [
            annotate(s, p, st.pseudo_label) for s, p, st in zip(scans, picks, stats, strict=True)
        ]
        assert sum(d.annotated for d in done) <= 250
        for s, b, d in zip(scans, before, done, strict=True):
            changed = s.labels != b
            assert (b[changed] == UNLABELLED).all()
            assert (s.labels[changed] == s.truth[changed]).all()
            assert not (changed & s.void).any()
            assert int(changed.sum()) == d.annotated and 0 <= d.corrected <= d.annotated
    # annotated pixels are never picked again
    picks = select(strategy, scans, stats, 250, params=PARAMS, cubes=_cubes(scans), rng=rng)
    for s, p in zip(scans, picks, strict=True):
        assert not (p & (s.labels != UNLABELLED)).any()


def test_strategies_pick_different_regions(
    pool: tuple[list[PoolScan], list[EnsembleStats]],
) -> None:
    scans, stats = pool
    picks = {
        s: select(
            s, scans, stats, 200, params=PARAMS, cubes=_cubes(scans), rng=np.random.default_rng(2)
        )
        for s in STRATEGIES
    }
    block_a = np.zeros((H, W), bool)
    block_a[10:20, 10:30] = True
    block_b = np.zeros((H, W), bool)
    block_b[22:32, 60:80] = True
    mi_hits = sum(int((p & block_a).sum()) for p in picks["uncertainty"])
    ent_hits = sum(int((p & block_b).sum()) for p in picks["entropy"])
    assert mi_hits >= 0.9 * 200  # mutual information: where the members disagree
    assert ent_hits >= 0.9 * 200  # entropy: the uniform block has the highest entropy
    for a, b in [("uncertainty", "entropy"), ("uncertainty", "random"), ("entropy", "random")]:
        overlap = sum(int((x & y).sum()) for x, y in zip(picks[a], picks[b], strict=True))
        assert overlap < 0.3 * 200, (a, b, overlap)


def test_region_queue_widens_when_regions_run_out(
    pool: tuple[list[PoolScan], list[EnsembleStats]],
) -> None:
    scans, stats = pool
    narrow = OracleParams(review=ReviewParams(min_area=8, top_fraction=0.01), max_widen=4)
    picks = select("entropy", scans, stats, 2000, params=narrow, rng=np.random.default_rng(0))
    assert sum(int(p.sum()) for p in picks) == 2000
    none = OracleParams(review=ReviewParams(min_area=8, top_fraction=0.01), max_widen=0)
    picks = select("entropy", scans, stats, 2000, params=none, rng=np.random.default_rng(0))
    assert sum(int(p.sum()) for p in picks) < 2000


def test_random_blocks_wrap_the_seam_and_keep_to_free_pixels() -> None:
    free = np.ones((20, 50), bool)
    free[:, 20:30] = False
    rng = np.random.default_rng(3)
    picks = random_blocks([free], 400, [49], rng=rng)
    assert int(picks[0].sum()) == 400 and not (picks[0] & ~free).any()
    seam = np.zeros((20, 50), bool)
    seam[:, [0, 49]] = True
    (pick,) = random_blocks([seam], 10, [25], rng=rng)
    assert int(pick.sum()) == 10
    blocks = [
        random_blocks([np.ones((9, 9), bool)], 9, [9], rng=np.random.default_rng(s))[0]
        for s in range(20)
    ]
    assert any(b[:, 0].any() and b[:, -1].any() for b in blocks)  # a block crossed the seam


def test_seed_labels_paint_exactly_the_asked_pixels() -> None:
    scan, _ = _scan("s", 0)
    done = seed_labels(scan, 123, side=4, rng=np.random.default_rng(0))
    assert done.annotated == 123 == scan.labelled_pixels
    labelled = (scan.labels != UNLABELLED) & ~scan.void
    assert (scan.labels[labelled] == scan.truth[labelled]).all()
    assert (scan.labels[scan.void] == 0).all()


def test_unknown_strategy_is_refused(pool: tuple[list[PoolScan], list[EnsembleStats]]) -> None:
    scans, stats = pool
    with pytest.raises(ValueError, match="unknown strategy"):
        select("greedy", scans, stats, 10, rng=np.random.default_rng(0))
