"""``spherelabel bench synth``: time per synthetic scan for each preset.

Anchor: the cheapest possible scanner, a plain numpy ray–plane intersection of the same beams
(build the jittered beam directions, intersect the ground plane, form the points). The ratio
synthetic / anchor says what the scene (terrain relief, thousands of primitives, returns model)
costs on top of casting the same number of beams at all.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from spherelabel.synthetic import PRESETS, SynthParams, generate_scan

from .report import markdown_table, timeit, write_results


def plane_cast(params: SynthParams, height: float, seed: int = 0) -> np.ndarray:
    """The anchor: points (M, 3) where the jittered beams of ``params`` meet z = -height."""
    d = params.ray_grid().directions(params.jitter, np.random.default_rng(seed))
    with np.errstate(divide="ignore"):
        t = -height / d[:, 2]
    hit = (t > 0) & (t < params.max_range_m)
    return (d[hit] * t[hit, None]).astype(np.float32)


def _case(name: str, params: SynthParams, repeat: int) -> dict[str, Any]:
    """Median time of one scan of preset ``name`` and of the anchor on the same beams."""
    height = PRESETS[name].scanner_height_m
    anchor_s, anchor_runs = timeit(lambda: plane_cast(params, height))
    points: list[int] = []
    synth_s, synth_runs = timeit(
        lambda: points.append(len(generate_scan(name, 0, params))), repeat=repeat
    )
    return {
        "schema": PRESETS[name].schema,
        "beams": math.prod(params.ray_grid().shape),
        "points": points[-1],
        "synth_median_s": synth_s,
        "synth_runs_s": synth_runs,
        "anchor_median_s": anchor_s,
        "anchor_runs_s": anchor_runs,
        "ratio": synth_s / anchor_s,
    }


def run(*, json_path: str | Path | None, repeat: int = 3) -> str:
    """Time every preset and the anchor; write JSON and the benchmarks.md section."""
    params = SynthParams()
    cases = {name: _case(name, params, repeat) for name in PRESETS}
    rows = [
        [
            n,
            f"{c['beams']:,}",
            f"{c['points']:,}",
            c["synth_median_s"],
            c["anchor_median_s"],
            c["ratio"],
        ]
        for n, c in cases.items()
    ]
    table = markdown_table(
        ["preset", "beams", "points/scan", "synth s (median)", "numpy ray–plane s", "ratio"], rows
    )
    notes = (
        f"`spherelabel bench synth`: one scan per preset (seed 0), median of {repeat} runs, one "
        "process. Anchor: a plain numpy ray–plane intersection of the same jittered beams "
        "(median of 3). Ratio = synthetic / anchor."
    )
    write_results("synth", {"cases": cases}, table, json_path=json_path, notes=notes)
    return table
