"""The scene presets: which layout, class schema and scanner height each one uses."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError
from . import forest, mangrove, urban
from .scene import Scene


@dataclass(frozen=True)
class Preset:
    """A scene layout: ``build(rng, scanner_height, stations)`` and the schema its labels use."""

    name: str
    schema: str
    scanner_height_m: float
    build: Callable[[np.random.Generator, float, np.ndarray], Scene]
    description: str


PRESETS: dict[str, Preset] = {
    p.name: p
    for p in [
        Preset("mangrove", "mangrove3d", 1.2, mangrove.build, "Mangrove3D-like mangrove plot"),
        Preset("forest", "forestsemantic", 1.5, forest.build, "ForestSemantic-like boreal plot"),
        Preset("urban", "semantic3d", 1.7, urban.build, "Semantic3D-like street"),
    ]
}


def get_preset(name: str) -> Preset:
    """The preset called ``name``, or a ConfigError listing the valid names."""
    try:
        return PRESETS[name]
    except KeyError:
        raise ConfigError(
            f"unknown synthetic scene preset {name!r}", hint=f"use one of {', '.join(PRESETS)}"
        ) from None


def build_scene(
    name: str,
    rng: np.random.Generator,
    scanner_height_m: float | None = None,
    stations: np.ndarray | None = None,
) -> Scene:
    """Lay out preset ``name`` from ``rng`` around the scene origin.

    Scanners stand ``scanner_height_m`` (None: the preset's) above the mean ground at
    ``stations`` ((S, 2) xy, default the origin), which trees and objects keep clear of.
    """
    preset = get_preset(name)
    height = preset.scanner_height_m if scanner_height_m is None else scanner_height_m
    where = np.zeros((1, 2)) if stations is None else np.asarray(stations, float).reshape(-1, 2)
    return preset.build(rng, height, where)
