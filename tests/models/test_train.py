"""Training a member: it learns, stops early, reports progress, warm starts, is reproducible."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from models.tiling import TileParams
from models.train import EpochReport, TrainParams, augment, train_member
from spherelabel import metrics
from spherelabel.errors import ConfigError
from spherelabel.schemas import ClassSchema

from .conftest import toy_scan

TILES = TileParams(n_tiles=3, buffer=16)


def _params(**kw: object) -> TrainParams:
    base = dict(epochs=15, patience=15, lr=1e-2, batch_size=3, tiles=TILES, device="cpu")
    return TrainParams(**(base | kw))


def test_tiny_member_learns_better_than_a_constant_predictor(schema: ClassSchema) -> None:
    train, val = [toy_scan("a", 0), toy_scan("b", 1)], [toy_scan("c", 2)]
    reports: list[EpochReport] = []
    fractions: list[float] = []
    result = train_member(
        "unet_tiny",
        train,
        val,
        schema=schema,
        stack="IRZ_N3_CAP",
        params=_params(),
        on_epoch=reports.append,
        progress=lambda f, m: fractions.append(f),
    )
    learnt = result.meta.metrics["val"]["miou_no_void"]
    truth, keep = val[0].labels, ~val[0].void
    assert truth is not None
    majority = np.bincount(truth[keep]).argmax()
    constant = np.full_like(truth, majority)
    cm = metrics.confusion_matrix(constant, truth, schema.num_classes, mask=keep)
    baseline = metrics.miou(cm, include_void=False)
    assert learnt > 0.5 and learnt > 2.5 * baseline, (learnt, baseline)
    assert [r.epoch for r in reports] == list(range(1, 16)) and fractions[-1] == 1.0
    assert reports[-1].train_loss < reports[0].train_loss
    best = max(reports, key=lambda r: r.score)
    assert result.best_epoch == best.epoch and result.meta.metrics["epochs_run"] == 15
    # calibrated on the validation scan: a temperature, and an ECE no worse than before
    m = result.meta.metrics
    assert 0.05 <= m["temperature"] <= 20
    assert m["val_ece_calibrated"] <= m["val_ece"] + 1e-6


def test_early_stopping_keeps_the_best_epoch(schema: ClassSchema) -> None:
    train, val = [toy_scan("a", 0)], [toy_scan("c", 2)]
    result = train_member(
        "unet_tiny",
        train,
        val,
        schema=schema,
        stack="IRZ",
        params=_params(epochs=30, patience=1, lr=1e-1),
    )
    scores = [h.score for h in result.history]
    assert len(scores) < 30
    assert result.best_epoch == int(np.argmax(scores)) + 1
    assert scores[-1] <= max(scores)


def test_same_seed_same_training(schema: ClassSchema) -> None:
    runs = [
        train_member(
            "unet_tiny",
            [toy_scan("a", 0)],
            [],
            schema=schema,
            stack="IRZ",
            params=_params(epochs=2),
        )
        for _ in range(2)
    ]
    assert [h.train_loss for h in runs[0].history] == [h.train_loss for h in runs[1].history]
    a, b = (r.model.state_dict() for r in runs)
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_warm_start_continues_and_checks_compatibility(schema: ClassSchema, tmp_path) -> None:
    first = train_member(
        "unet_tiny",
        [toy_scan("a", 0)],
        [],
        schema=schema,
        stack="IRZ",
        params=_params(epochs=3),
        out=tmp_path / "unet_tiny.pt",
    )
    second = train_member(
        "unet_tiny",
        [toy_scan("a", 0)],
        [],
        schema=schema,
        stack="IRZ",
        params=_params(epochs=1),
        init_from=tmp_path / "unet_tiny.pt",
    )
    assert second.history[0].train_loss < first.history[0].train_loss
    assert second.meta.inputs == first.meta.inputs  # normalisation kept from the checkpoint
    assert second.meta.encoder_init.startswith("warm start")
    with pytest.raises(ConfigError, match="cannot warm start"):
        train_member(
            "unet_tiny",
            [toy_scan("a", 0)],
            [],
            schema=schema,
            stack="IRZ_N3",
            params=_params(epochs=1),
            init_from=tmp_path / "unet_tiny.pt",
        )


def test_augmentation_moves_labels_with_pixels() -> None:
    rng = np.random.default_rng(3)
    h, w = 4, 10
    column = torch.arange(w, dtype=torch.float32).expand(h, w)
    image = torch.stack([100 * c + column for c in range(6)])  # channel c, column j: 100c + j
    groups = [[0, 1, 2], [3, 4, 5]]
    for _ in range(6):
        x, y, wt = augment(
            image,
            column.long(),
            column.clone(),
            rng=rng,
            groups=groups,
            shift=True,
            flip=True,
            channel_shuffle=True,
        )
        assert torch.equal(wt, y.float())  # weights move with labels
        for j in range(w):
            for g in groups:  # each group's channels, shuffled only among themselves
                got = sorted(x[g, 0, j].tolist())
                assert got == [100.0 * c + float(y[0, j]) for c in g]


def test_precise_batchnorm_makes_eval_match_training_statistics() -> None:
    from models.members import MemberConfig, build_member
    from models.train import recalibrate_batchnorm

    torch.manual_seed(0)
    model = build_member(MemberConfig(name="unet_tiny", in_channels=3, num_classes=4))
    x = 3.0 + 2.0 * torch.randn(4, 3, 32, 64)  # far from the initial running statistics
    with torch.no_grad():
        train_out = model.train()(x)
        stale = model.eval()(x)
        recalibrate_batchnorm(model, x, 4, torch.device("cpu"), amp=False)
        fresh = model.eval()(x)
    # the same statistics, up to the unbiased variance the running estimate keeps
    before = (stale - train_out).abs().mean()
    after = (fresh - train_out).abs().mean()
    assert after < 0.1 * before, (float(after), float(before))
    bn = next(m for m in model.modules() if isinstance(m, torch.nn.BatchNorm2d))
    assert bn.momentum == 0.1  # restored


def test_labelled_tiles_one_more_than_a_batch_train(schema: ClassSchema) -> None:
    # 2 scans × 3 tiles with batch size 5: the last batch of one tile joins the first (M1)
    train = [toy_scan("a", 0), toy_scan("b", 1)]
    reports: list[EpochReport] = []
    train_member(
        "unet_tiny",
        train,
        [],
        schema=schema,
        stack="IRZ",
        params=_params(epochs=1, batch_size=5),
        on_epoch=reports.append,
    )
    assert len(reports) == 1 and np.isfinite(reports[0].train_loss)


def test_batches_never_leave_a_single_sample() -> None:
    from models.train import _batches

    sizes = {n: [len(b) for b in _batches(torch.arange(n), 5)] for n in (1, 5, 6, 7, 11)}
    assert sizes == {1: [1], 5: [5], 6: [6], 7: [5, 2], 11: [5, 6]}


def test_progress_after_every_batch_and_a_raising_callback_stops_training(
    schema: ClassSchema,
) -> None:
    calls: list[tuple[float, str]] = []

    class Stop(Exception):
        pass

    def progress(fraction: float, message: str) -> None:
        calls.append((fraction, message))
        if len(calls) == 2:
            raise Stop

    with pytest.raises(Stop):
        train_member(
            "unet_tiny",
            [toy_scan("a", 0), toy_scan("b", 1)],
            [],
            schema=schema,
            stack="IRZ",
            params=_params(epochs=5, batch_size=2, rare_repeat=1),  # no repeated rare tiles
            progress=progress,
        )
    # 6 tiles in batches of 2: the first two batches of epoch 1 are 1/15 and 2/15 of the run
    assert [round(f * 15, 6) for f, _ in calls] == [1.0, 2.0]
    assert calls[0][1].startswith("batch 1/3")


def test_time_budget_stops_after_the_epoch_that_spends_it(schema: ClassSchema) -> None:
    result = train_member(
        "unet_tiny",
        [toy_scan("a", 0)],
        [toy_scan("c", 2)],
        schema=schema,
        stack="IRZ",
        params=_params(epochs=20, patience=20, time_budget_s=1e-6),
    )
    assert len(result.history) == 1 and result.best_epoch == 1


def test_val_probs_are_the_best_members_calibrated_probabilities(schema: ClassSchema) -> None:
    from models.infer import member_logits, member_probs

    val = [toy_scan("c", 2), toy_scan("d", 3)]
    result = train_member(
        "unet_tiny",
        [toy_scan("a", 0)],
        val,
        schema=schema,
        stack="IRZ",
        params=_params(epochs=3, patience=3),
    )
    assert len(result.val_probs) == 2
    inputs = result.meta.inputs
    for sample, stored in zip(val, result.val_probs, strict=True):
        image = inputs.normalise(sample.select(inputs.channels), sample.void)
        z = member_logits(result.model, image, TILES, device=torch.device("cpu"))
        temperature = float(result.meta.metrics["temperature"])  # as inference applies it
        fresh = member_probs(z / temperature, int(schema.void or 0)).numpy()
        assert stored.dtype == np.float16 and stored.shape == fresh.shape
        assert np.abs(stored.astype(np.float32) - fresh).max() < 2e-3
