"""The ensemble members' names, in a module that imports nothing heavy: every command's argument
parser shows the default ensemble, and a CLI start should not pay for pydantic to do it."""

from __future__ import annotations

from typing import Literal

MemberName = Literal[
    "unetpp_r34",
    "deeplabv3p_effb3",
    "segformer_mitb1",
    "unet_r18",
    "deeplabv3p_mnv2",
    "segformer_mitb0",
    "unet_tiny",
]
"""The ensemble members a train job may name: ``models.registry``'s names (the server imports no
``models``; tests/server/test_validation_at_door.py keeps the two equal)."""

DEFAULT_MEMBERS: tuple[MemberName, ...] = ("unet_r18", "deeplabv3p_mnv2", "segformer_mitb0")
"""The demo-size ensemble (U-Net, DeepLabV3+, SegFormer): what a train job cycles through when it
names no members, the CLI's and the retrain policy's default."""
