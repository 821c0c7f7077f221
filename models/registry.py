"""The registry of ensemble members: a name -> (smp architecture, encoder, fixed kwargs).

The paper's ensemble is UNet++/ResNet-34, DeepLabV3+/EfficientNet-B3 and SegFormer/MiT-B1
(``PAPER_ENSEMBLE``). Smaller members train on a CPU for the demo and the tests (with lighter
decoders; ``unet_tiny``); the default ensemble is ``contracts.members.DEFAULT_MEMBERS``. A member's
name plus its build options (channels, classes, fusion) is all a checkpoint needs to rebuild it,
as in smp's model zoo (so a checkpoint saved before a member's definition changed no longer
loads).
This module imports no torch: the CLI lists members without loading it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from spherelabel.errors import ConfigError


@dataclass(frozen=True)
class MemberSpec:
    """How to build one member.

    Attributes:
        name: registry key (``unetpp_r34``).
        arch: smp class name (``UnetPlusPlus``, ``DeepLabV3Plus``, ``Segformer``, ``Unet``).
        encoder: smp encoder name (``resnet34``, ``efficientnet-b3``, ``mit_b1``…).
        arch_kwargs: fixed keyword arguments of the smp class (decoder sizes, encoder depth).
        encoder_kwargs: keyword arguments ``smp.encoders.get_encoder`` needs to rebuild the same
            encoder the architecture builds (DeepLabV3+ dilates its encoder to output stride 16).
        description: one line for ``--help`` and reports.
    """

    name: str
    arch: str
    encoder: str
    arch_kwargs: dict[str, Any] = field(default_factory=dict)
    encoder_kwargs: dict[str, Any] = field(default_factory=dict)
    description: str = ""

    @property
    def encoder_depth(self) -> int:
        return int(self.arch_kwargs.get("encoder_depth", 5))


_MEMBERS: dict[str, MemberSpec] = {}


def register_member(spec: MemberSpec) -> MemberSpec:
    """Add a member to the registry (names are unique)."""
    if spec.name in _MEMBERS:
        raise ValueError(f"member {spec.name!r} is already registered")
    _MEMBERS[spec.name] = spec
    return spec


def member_names() -> list[str]:
    return sorted(_MEMBERS)


def get_member_spec(name: str) -> MemberSpec:
    """The spec of a registered member; an unknown name is a ConfigError naming the choices."""
    try:
        return _MEMBERS[name]
    except KeyError:
        raise ConfigError(
            f"unknown ensemble member {name!r}", hint=f"choose from {', '.join(member_names())}"
        ) from None


def parse_member_list(text: str) -> list[str]:
    """``"a,b,c"`` -> checked member names (order kept, repeats refused)."""
    names = [t.strip() for t in text.split(",") if t.strip()]
    if not names:
        raise ConfigError(
            "no ensemble member named", hint=f"choose from {', '.join(member_names())}"
        )
    if len(set(names)) != len(names):
        raise ConfigError(f"member list {text!r} names a member twice")
    for name in names:
        get_member_spec(name)
    return names


_DEEPLAB_OS = 16  # smp's default output stride for DeepLabV3+
# Demo members train on a CPU: smp's default U-Net decoder (256, 128, 64, 32, 16) costs about as
# much as the ResNet-18 encoder; half of it makes a training step ~25 % cheaper (1 thread, 5
# tiles of 288 x 224), as does SegFormer's head at 64 channels instead of 128 (~35 %).
_DEMO_UNET_DECODER = (128, 64, 32, 16, 16)

for _spec in (
    MemberSpec("unetpp_r34", "UnetPlusPlus", "resnet34", description="UNet++ / ResNet-34 (paper)"),
    MemberSpec(
        "deeplabv3p_effb3",
        "DeepLabV3Plus",
        "efficientnet-b3",
        arch_kwargs={"encoder_output_stride": _DEEPLAB_OS},
        encoder_kwargs={"output_stride": _DEEPLAB_OS},
        description="DeepLabV3+ / EfficientNet-B3 (paper)",
    ),
    MemberSpec("segformer_mitb1", "Segformer", "mit_b1", description="SegFormer / MiT-B1 (paper)"),
    MemberSpec(
        "unet_r18",
        "Unet",
        "resnet18",
        arch_kwargs={"decoder_channels": _DEMO_UNET_DECODER},
        description="U-Net / ResNet-18, half-width decoder (demo size)",
    ),
    MemberSpec(
        "deeplabv3p_mnv2",
        "DeepLabV3Plus",
        "mobilenet_v2",
        arch_kwargs={"encoder_output_stride": _DEEPLAB_OS, "decoder_channels": 128},
        encoder_kwargs={"output_stride": _DEEPLAB_OS},
        description="DeepLabV3+ / MobileNet-V2 (demo size)",
    ),
    MemberSpec(
        "segformer_mitb0",
        "Segformer",
        "mit_b0",
        arch_kwargs={"decoder_segmentation_channels": 64},
        description="SegFormer / MiT-B0 (demo size)",
    ),
    MemberSpec(
        "unet_tiny",
        "Unet",
        "tu-mobilenetv3_small_050",
        arch_kwargs={"encoder_depth": 3, "decoder_channels": (32, 16, 8)},
        description="3-level U-Net / MobileNetV3-small-0.5, 0.3 M parameters (unit tests)",
    ),
):
    register_member(_spec)

PAPER_ENSEMBLE: tuple[str, ...] = ("unetpp_r34", "deeplabv3p_effb3", "segformer_mitb1")
