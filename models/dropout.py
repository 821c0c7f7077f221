"""Channel dropout before a member's segmentation head, for training and for MC-dropout.

MC-dropout (Gal & Ghahramani 2016) samples a network's weights by keeping dropout on at inference:
the spread of N stochastic passes is a second measure of epistemic uncertainty beside the
disagreement of the members. smp's segmentation models have no dropout of their own, so one is
hooked in front of ``segmentation_head`` (the decoder's output features); it adds no parameters,
so a checkpoint loads with or without it and records the rate in its training options
(``TrainParams.head_dropout``).
"""

from __future__ import annotations

from typing import Any

import torch.nn.functional as F
from torch import nn
from torch.utils.hooks import RemovableHandle

from spherelabel.errors import ConfigError

DEFAULT_MC_RATE = 0.1  # for members trained without dropout: a mild, untrained perturbation


class HeadDropout:
    """A forward pre-hook on ``model.segmentation_head``: 2D dropout of rate ``p`` on its input,
    in training mode always and in eval mode while ``sampling`` is set."""

    def __init__(self, model: nn.Module, p: float) -> None:
        head = getattr(model, "segmentation_head", None)
        if not isinstance(head, nn.Module):
            raise ConfigError(f"{type(model).__name__} has no segmentation head to drop out before")
        if not 0.0 < p < 1.0:
            raise ConfigError(f"dropout rate must be in (0, 1), got {p}")
        self.p = p
        self.sampling = False
        self._model = model
        self._handle: RemovableHandle = head.register_forward_pre_hook(self._hook)

    def _hook(self, _module: nn.Module, args: tuple[Any, ...]) -> tuple[Any, ...]:
        active = self._model.training or self.sampling
        return (F.dropout2d(args[0], self.p, training=active), *args[1:])

    def remove(self) -> None:
        self._handle.remove()


def mc_rate(train_options: dict[str, Any], override: float | None = None) -> float:
    """The dropout rate of MC sampling: ``override``, else the rate the member trained with,
    else ``DEFAULT_MC_RATE``."""
    if override is not None:
        return override
    trained = float(train_options.get("head_dropout", 0.0) or 0.0)
    return trained if trained > 0 else DEFAULT_MC_RATE
