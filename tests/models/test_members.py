"""Registry and members: every member builds with random init and runs; multi-encoder fusion."""

from __future__ import annotations

import time
from pathlib import Path

import huggingface_hub.constants
import pytest
import torch

from contracts.members import DEFAULT_MEMBERS
from models.fusion import MultiEncoder
from models.members import MemberConfig, build_member, encoder_state
from models.registry import PAPER_ENSEMBLE, member_names, parse_member_list
from spherelabel.errors import ConfigError, SphereLabelError


@pytest.mark.parametrize("name", member_names())
def test_member_builds_and_runs_on_a_small_tile(name: str) -> None:
    torch.manual_seed(0)
    model = build_member(MemberConfig(name=name, in_channels=3, num_classes=6)).eval()
    with torch.inference_mode():
        out = model(torch.randn(2, 3, 64, 96))
    assert out.shape == (2, 6, 64, 96) and torch.isfinite(out).all()


@pytest.mark.slow
@pytest.mark.parametrize("name", PAPER_ENSEMBLE + DEFAULT_MEMBERS)
def test_member_multi_encoder_on_nine_channels(name: str) -> None:
    model = build_member(MemberConfig(name=name, in_channels=9, num_classes=8)).eval()
    assert isinstance(model.encoder, MultiEncoder) and model.encoder.groups == 3
    with torch.inference_mode():
        out = model(torch.randn(1, 9, 64, 64))
    assert out.shape == (1, 8, 64, 64)


def test_multi_encoder_forward_for_nine_channels_trains() -> None:
    model = build_member(MemberConfig(name="unet_tiny", in_channels=9, num_classes=5))
    x = torch.randn(2, 9, 32, 64, requires_grad=True)
    out = model(x)
    assert out.shape == (2, 5, 32, 64)
    out.sum().backward()
    for g in range(3):  # every group reaches the output through its own encoder
        assert x.grad[:, 3 * g : 3 * g + 3].abs().sum() > 0
        stem = next(model.encoder.encoders[g].parameters())
        assert stem.grad is not None and stem.grad.abs().sum() > 0


def test_multi_encoder_starts_as_the_mean_of_its_groups() -> None:
    """Identical groups through identical encoders give exactly one encoder's features."""
    single = build_member(MemberConfig(name="unet_tiny", in_channels=3, num_classes=4)).eval()
    multi = build_member(MemberConfig(name="unet_tiny", in_channels=9, num_classes=4)).eval()
    for enc in multi.encoder.encoders:
        enc.load_state_dict(single.encoder.state_dict())
    x = torch.randn(1, 3, 32, 32)
    with torch.inference_mode():
        a = single.encoder(x)
        b = multi.encoder(x.repeat(1, 3, 1, 1))
    for level in range(1, len(a)):
        torch.testing.assert_close(a[level], b[level], rtol=1e-5, atol=1e-5)


def test_early_fusion_takes_every_channel_in_one_encoder() -> None:
    model = build_member(
        MemberConfig(name="unet_tiny", in_channels=7, num_classes=4, fusion="early")
    )
    assert not isinstance(model.encoder, MultiEncoder)
    assert model(torch.randn(2, 7, 32, 32)).shape == (2, 4, 32, 32)
    with pytest.raises(ValueError, match="3×N"):
        MemberConfig(name="unet_tiny", in_channels=7, num_classes=4, fusion="multi")


def test_member_names_are_checked() -> None:
    assert parse_member_list("unet_r18, segformer_mitb0") == ["unet_r18", "segformer_mitb0"]
    with pytest.raises(ConfigError, match="unknown ensemble member"):
        parse_member_list("unet_r18,resnet_nope")
    with pytest.raises(ConfigError, match="twice"):
        parse_member_list("unet_r18,unet_r18")


def test_imagenet_weights_offline_fail_fast(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.setattr(huggingface_hub.constants, "HF_HUB_CACHE", str(tmp_path))
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    t0 = time.perf_counter()
    with pytest.raises(SphereLabelError, match="not cached"):
        build_member(
            MemberConfig(name="unet_r18", in_channels=3, num_classes=4), encoder_weights="imagenet"
        )
    assert time.perf_counter() - t0 < 10


def test_encoder_weights_from_a_local_folder(tmp_path: Path) -> None:
    source = build_member(MemberConfig(name="unet_r18", in_channels=3, num_classes=4))
    torch.save(source.encoder.state_dict(), tmp_path / "resnet18.pth")
    model = build_member(
        MemberConfig(name="unet_r18", in_channels=6, num_classes=4), encoder_weights=tmp_path
    )
    for enc in model.encoder.encoders:
        assert torch.equal(enc.conv1.weight, source.encoder.conv1.weight)
    with pytest.raises(ConfigError, match="no weights file"):
        encoder_state("mit_b0", tmp_path)
