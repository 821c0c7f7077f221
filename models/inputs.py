"""The network input: which channels (a named feature stack) and how they are normalised.

Saved in every checkpoint, so a member reads any projected folder that holds its stack's channels.
Channels are standardised with the training set's mean and standard deviation over pixels with a
return; pixels without a return (Void) are 0 after normalisation, whatever the map held there.
"""

from __future__ import annotations

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from spherelabel.errors import ConfigError
from spherelabel.stacks import resolve


class InputSpec(BaseModel):
    """Stack recipe and normalisation.

    Attributes:
        stack: canonical stack name (``IRZ_N3_CAP``).
        channels: channel names in network order (3 per group).
        groups: the stack's base groups in order.
        mean, std: per-channel statistics over training pixels with a return.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    stack: str
    channels: list[str]
    groups: list[str]
    mean: list[float]
    std: list[float] = Field(min_length=1)

    @property
    def in_channels(self) -> int:
        return len(self.channels)

    def normalise(self, cube: np.ndarray, void: np.ndarray) -> np.ndarray:
        """(C, H, W) float32 in ``channels`` order -> standardised copy; 0 where ``void`` (H, W)."""
        mean = np.asarray(self.mean, dtype=np.float32)[:, None, None]
        std = np.asarray(self.std, dtype=np.float32)[:, None, None]
        out = (cube.astype(np.float32, copy=False) - mean) / std
        out[:, void] = 0.0
        return np.nan_to_num(out, copy=False, nan=0.0, posinf=0.0, neginf=0.0)


def stack_channels(stack: str) -> tuple[str, list[str], list[str]]:
    """Canonical name, channel names and groups of a stack name (ConfigError if unknown)."""
    resolved = resolve(stack)
    return resolved.name, resolved.channels, list(resolved.groups)


def fit_input_spec(stack: str, cubes: list[np.ndarray], voids: list[np.ndarray]) -> InputSpec:
    """Per-channel statistics of ``cubes`` ((C, H, W) float32, the stack's channel order) over
    pixels with a return (``voids`` (H, W) bool False)."""
    name, channels, groups = stack_channels(stack)
    total = np.zeros(len(channels), dtype=np.float64)
    square = np.zeros(len(channels), dtype=np.float64)
    count = 0
    for cube, void in zip(cubes, voids, strict=True):
        values = cube[:, ~void].astype(np.float64)
        values = np.where(np.isfinite(values), values, 0.0)
        total += values.sum(axis=1)
        square += (values**2).sum(axis=1)
        count += values.shape[1]
    if count == 0:
        raise ConfigError("the training scans have no pixel with a return")
    mean = total / count
    std = np.sqrt(np.maximum(square / count - mean**2, 0.0))
    std = np.where(std > 1e-6, std, 1.0)  # a constant channel is left centred, not blown up
    return InputSpec(
        stack=name, channels=channels, groups=groups, mean=mean.tolist(), std=std.tolist()
    )
