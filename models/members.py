"""Build ensemble members from the registry: smp decoder and head, early or multi-encoder fusion.

Encoders start from random weights unless the user enables ImageNet weights (``"imagenet"``:
downloaded once from the smp hub or taken from its cache, or a local file/folder). A download that
cannot happen fails at once with a SphereLabelError instead of hanging.
"""

from __future__ import annotations

import os
import socket
from pathlib import Path
from typing import Any, Literal

import segmentation_models_pytorch as smp
import torch
from pydantic import BaseModel, ConfigDict, Field, model_validator
from torch import nn

from spherelabel.errors import ConfigError, SphereLabelError

from .fusion import MultiEncoder
from .registry import MemberSpec, get_member_spec

Fusion = Literal["early", "multi"]
EncoderWeights = str | Path | None
"""None = random init; "imagenet" = smp hub (cache first); a file, or a folder of <encoder>.*."""

_HUB_HOST = ("huggingface.co", 443)


class MemberConfig(BaseModel):
    """Everything needed to rebuild a member's network (saved in its checkpoint)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    name: str
    in_channels: int = Field(ge=1)
    num_classes: int = Field(ge=2)
    fusion: Fusion = "multi"

    @model_validator(mode="after")
    def _check(self) -> MemberConfig:
        get_member_spec(self.name)
        if self.fusion == "multi" and self.in_channels % 3:
            raise ValueError(f"multi-encoder fusion needs 3×N channels, got {self.in_channels}")
        return self

    @property
    def groups(self) -> int:
        """Encoders in the network: one per 3-channel group, or 1 for early fusion."""
        return self.in_channels // 3 if self.fusion == "multi" else 1


def build_member(config: MemberConfig, *, encoder_weights: EncoderWeights = None) -> nn.Module:
    """The member's smp model, with its encoder replaced by ours (weights, fusion).

    The model maps (B, in_channels, H, W) float32 to (B, num_classes, H, W) logits; H and W must be
    multiples of the encoder's output stride (32), which the tiling guarantees.
    """
    spec = get_member_spec(config.name)
    state = encoder_state(spec.encoder, encoder_weights)
    model = smp.create_model(
        spec.arch,
        encoder_name=spec.encoder,
        encoder_weights=None,
        in_channels=config.in_channels,
        classes=config.num_classes,
        **spec.arch_kwargs,
    )
    if config.groups > 1:
        model.encoder = MultiEncoder([_encoder(spec, 3, state) for _ in range(config.groups)])
    elif state is not None:
        model.encoder = _encoder(spec, config.in_channels, state)
    return model


def weights_note(encoder_weights: EncoderWeights) -> str:
    """The one line the CLI prints about how encoders were initialised."""
    if encoder_weights is None:
        return (
            "encoders start from random weights (ImageNet weights are off; enable them with "
            "--encoder-weights imagenet or a local folder of smp encoder files)"
        )
    return f"encoders start from ImageNet weights ({encoder_weights})"


def _encoder(spec: MemberSpec, in_channels: int, state: dict[str, Any] | None) -> nn.Module:
    enc = smp.encoders.get_encoder(
        spec.encoder, in_channels=3, depth=spec.encoder_depth, weights=None, **spec.encoder_kwargs
    )
    if state is not None:
        enc.load_state_dict(dict(state))
    if in_channels != 3:
        enc.set_in_channels(in_channels, pretrained=state is not None)
    return enc


def encoder_state(encoder: str, weights: EncoderWeights) -> dict[str, torch.Tensor] | None:
    """Pretrained state dict of an smp encoder, or None for random initialisation."""
    if weights is None:
        return None
    if str(weights) == "imagenet":
        return _load_weights_file(_imagenet_file(encoder))
    path = Path(weights)
    if path.is_dir():
        found = sorted(p for p in path.glob(f"{encoder}.*") if p.suffix in {".safetensors", ".pth"})
        if not found:
            raise ConfigError(
                f"no weights file for encoder {encoder!r} in the folder",
                path=path,
                hint=f"put {encoder}.safetensors (smp hub format) or {encoder}.pth there",
            )
        path = found[0]
    if not path.is_file():
        raise ConfigError("encoder weights file not found", path=path)
    return _load_weights_file(path)


def _load_weights_file(path: Path) -> dict[str, torch.Tensor]:
    try:
        if path.suffix == ".safetensors":
            from safetensors.torch import load_file

            return load_file(str(path), device="cpu")
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch and safetensors raise many types for a bad file
        raise ConfigError(f"cannot read encoder weights: {exc}", path=path) from exc
    if isinstance(obj, dict) and isinstance(obj.get("state_dict"), dict):
        obj = obj["state_dict"]
    if not isinstance(obj, dict):
        raise ConfigError("encoder weights file holds no state dict", path=path)
    return obj


def _imagenet_file(encoder: str) -> Path:
    """The smp hub's ImageNet weights for ``encoder``: from the cache, else downloaded if online."""
    from huggingface_hub import hf_hub_download

    try:
        settings = smp.encoders.encoders[encoder]["pretrained_settings"]["imagenet"]
    except KeyError:
        raise ConfigError(f"encoder {encoder!r} has no ImageNet weights in smp") from None
    repo, rev = settings["repo_id"], settings["revision"]
    try:
        return Path(hf_hub_download(repo, "model.safetensors", revision=rev, local_files_only=True))
    except Exception:  # not cached (huggingface_hub raises several types); try the network
        pass
    if os.environ.get("HF_HUB_OFFLINE") or not _hub_reachable():
        raise SphereLabelError(
            f"ImageNet weights for {encoder} are not cached and {_HUB_HOST[0]} cannot be reached",
            hint=f"download model.safetensors of https://huggingface.co/{repo} and pass it with "
            "--encoder-weights FOLDER (as <encoder>.safetensors), or leave weights off",
        )
    try:
        return Path(hf_hub_download(repo, "model.safetensors", revision=rev))
    except Exception as exc:
        raise SphereLabelError(f"downloading ImageNet weights for {encoder} failed: {exc}") from exc


def _hub_reachable(timeout: float = 3.0) -> bool:
    try:
        with socket.create_connection(_HUB_HOST, timeout=timeout):
            return True
    except OSError:
        return False
