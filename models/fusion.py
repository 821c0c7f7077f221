"""Multi-encoder fusion: one encoder per 3-channel feature group (paper, Stage 2, Fig. 3a).

Each group (I.R.Z, N3, C.A.P, …) goes through its own copy of the member's encoder, so ImageNet
filters apply to three channels as they were trained. The groups' features are concatenated level by
level and reduced back to the single encoder's width by a 1×1 convolution, so the member's own smp
decoder and head run unchanged on any 3×N-channel stack.
"""

from __future__ import annotations

import torch
from torch import nn


class MultiEncoder(nn.Module):
    """Drop-in replacement for an smp encoder that fuses ``len(encoders)`` 3-channel groups.

    Input (B, 3·N, H, W) float; channels ``3g..3g+2`` are group ``g``. Output: the list of features
    an smp encoder returns, with the channel widths of one encoder (``out_channels``).
    Level 0 is the input itself: smp decoders only read its spatial size, so it passes through
    unreduced. Levels with 0 channels (MiT's placeholder at stride 2) pass through as well.
    """

    def __init__(self, encoders: list[nn.Module]) -> None:
        super().__init__()
        if len(encoders) < 2:
            raise ValueError("multi-encoder fusion needs at least two groups")
        self.encoders = nn.ModuleList(encoders)
        first = encoders[0]
        self._single_channels: list[int] = list(first.out_channels)  # type: ignore[arg-type]
        self._output_stride = int(first.output_stride)  # type: ignore[arg-type]
        n = len(encoders)
        self.reducers = nn.ModuleList(
            [
                nn.Identity() if level == 0 or c == 0 else _mean_reducer(n, c)
                for level, c in enumerate(self._single_channels)
            ]
        )

    @property
    def groups(self) -> int:
        return len(self.encoders)

    @property
    def out_channels(self) -> list[int]:
        return [3 * self.groups, *self._single_channels[1:]]

    @property
    def output_stride(self) -> int:
        return self._output_stride

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        if x.shape[1] != 3 * self.groups:
            raise ValueError(f"expected {3 * self.groups} channels, got {x.shape[1]}")
        per_group = [enc(x[:, 3 * g : 3 * g + 3]) for g, enc in enumerate(self.encoders)]
        fused: list[torch.Tensor] = [x]
        for level in range(1, len(self._single_channels)):
            feats = [f[level] for f in per_group]
            if self._single_channels[level] == 0:
                fused.append(feats[0])
            else:
                fused.append(self.reducers[level](torch.cat(feats, dim=1)))
        return fused


def _mean_reducer(groups: int, channels: int) -> nn.Conv2d:
    """A linear 1×1 convolution (groups·c -> c) that starts as the mean over groups.

    Starting from the mean keeps the decoder's input in the range one encoder gives it; training
    then learns how much each group contributes per channel.
    """
    conv = nn.Conv2d(groups * channels, channels, kernel_size=1, bias=True)
    with torch.no_grad():
        eye = torch.eye(channels) / groups
        conv.weight.copy_(eye.repeat(1, groups)[:, :, None, None])
        assert conv.bias is not None
        nn.init.zeros_(conv.bias)
    return conv
