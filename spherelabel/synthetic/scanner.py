"""The synthetic TLS acquisition: parameters, and scans with per-point ground truth.

The scanner stands at the origin of its scene. Beams are cast every 0.25° in zenith and, finer
than the paper's 0.25° projection, every 0.225° in azimuth (540 × 1600 = 864 k beams over zenith
45–180°, about 0.8 M returns), barely jittered inside their cells: the 0.25° projection gets one
point in most pixels and two in about a tenth, as a real TLS has more points than grid pixels.

The default sweep leaves the blind cone above the scanner, as in the paper's Mangrove3D scans.
``inverted`` mirrors the sweep in the horizontal plane (blind cone below, leaving an empty disc
on the ground, as a TLS on a tripod does); the naming follows ``GridParams(inverted=True)``,
which projects such scans onto the same 45–180° grid.
"""

from __future__ import annotations

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from ..errors import ConfigError
from ..progress import ProgressFn, no_progress, scaled
from ..scan import ReadReport, Scan
from .raycast import NO_HIT, cast, detect
from .raygrid import RayGrid
from .scene import Scene
from .scenes import build_scene, get_preset

INTENSITY_SCALE = 65535.0
"""Intensities are written on the 16-bit scale of LAS files (the model gives 0–1)."""


class SynthParams(BaseModel):
    """How the synthetic scanner samples its scene."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    step_v_deg: float = Field(default=0.25, gt=0, le=5, description="beam step in zenith (°)")
    step_h_deg: float = Field(default=0.225, gt=0, le=5, description="beam step in azimuth (°)")
    zenith_min_deg: float = Field(default=45.0, ge=0, lt=180, description="first beam zenith (°)")
    zenith_max_deg: float = Field(default=180.0, gt=0, le=180, description="last beam zenith (°)")
    jitter: float = Field(
        default=0.05, ge=0, lt=0.5, description="beam jitter inside its cell (steps)"
    )
    max_range_m: float = Field(default=50.0, gt=0, description="no return beyond this range")
    min_range_m: float = Field(default=0.3, ge=0, description="no return closer than this")
    range_noise_m: float = Field(default=0.01, ge=0, description="σ of the Gaussian range noise")
    dropout: float = Field(default=0.01, ge=0, lt=1, description="share of returns lost at random")
    detection_threshold: float = Field(
        default=0.004, ge=0, description="weakest detected return (intensity model, 0–1)"
    )
    inverted: bool = Field(default=False, description="mirrored sweep: blind cone below, not above")
    scanner_height_m: float | None = Field(
        default=None, gt=0, description="None: the preset's height"
    )
    offset: tuple[float, float, float] = Field(
        default=(0.0, 0.0, 0.0), description="world position of the scanner (georeferenced offset)"
    )
    max_pairs: int = Field(
        default=1_000_000, ge=10_000, description="beam–primitive pairs per chunk"
    )

    @model_validator(mode="after")
    def _grid_fits(self) -> SynthParams:
        span = self.zenith_max_deg - self.zenith_min_deg
        if span <= 0:
            raise ValueError("zenith_max_deg must be larger than zenith_min_deg")
        columns = 360.0 / self.step_h_deg
        if abs(columns - round(columns)) > 1e-6:  # the azimuth is periodic
            raise ValueError(f"step_h_deg {self.step_h_deg:g} does not divide 360°")
        return self

    def ray_grid(self) -> RayGrid:
        return RayGrid(
            step_v_deg=self.step_v_deg,
            step_h_deg=self.step_h_deg,
            zenith_min_deg=self.zenith_min_deg,
            zenith_max_deg=self.zenith_max_deg,
            z_sign=-1.0 if self.inverted else 1.0,
        )


def generate_scan(
    preset: str = "mangrove",
    seed: int = 0,
    params: SynthParams | None = None,
    progress: ProgressFn = no_progress,
) -> Scan:
    """One synthetic scan of preset ``preset`` with ground-truth labels in the preset's schema.

    Deterministic: the same (preset, seed, params) gives identical arrays. The scene layout
    depends on (preset, seed, scanner height) only, so other acquisition parameters (steps,
    inverted, noise) scan the same scene. Points are relative to ``params.offset``; the pose is
    the identity rotation at the offset. ``fields`` holds the beam grid's ``row_index`` and
    ``column_index`` (int32).
    """
    return generate_plot(preset, seed, np.zeros((1, 2)), params, progress)[0]


def generate_plot(
    preset: str,
    seed: int,
    stations: np.ndarray,
    params: SynthParams | None = None,
    progress: ProgressFn = no_progress,
) -> list[Scan]:
    """Scans of one scene from several stations: a registered multi-scan plot.

    ``stations`` is (S, 2) float64 xy of the scanner positions in the scene (metres; keep them in
    open ground, e.g. on the street for ``urban``); trees and objects keep clear of all of them,
    so the scene differs from the one-station scene of the same seed. Scan i is centred on its
    station: its offset and pose translation are ``params.offset + (x_i, y_i, 0)``, so the
    scans' ``world_xyz()`` share one frame and can be merged. Station 0 with seed s equals
    ``generate_scan(seed=s)`` when it is the only station.
    """
    params = params or SynthParams()
    get_preset(preset)
    if seed < 0:
        raise ConfigError(f"seed must be >= 0, got {seed}")
    where = np.asarray(stations, dtype=np.float64).reshape(-1, 2)
    seqs = np.random.SeedSequence(seed).spawn(1 + 2 * len(where))
    scene = build_scene(
        preset, np.random.default_rng(seqs[0]), params.scanner_height_m, stations=where
    )
    scans = []
    for i, (x, y) in enumerate(where):
        step = scaled(progress, i / len(where), (i + 1) / len(where))
        step(0.05, f"{scene.primitive_count} primitives")
        scan = _scan(scene.shifted(x, y), params, seqs[1 + 2 * i], seqs[2 + 2 * i], step)
        scan.offset = scan.offset + [x, y, 0.0]
        scan.pose[:3, 3] = scan.offset
        scan.name = f"synth_{preset}_{seed:04d}" + (f"_st{i}" if len(where) > 1 else "")
        scan.source = f"synthetic:{preset}:seed={seed}"
        scan.report.notes[0] = (
            f"synthetic {preset} seed {seed}, station {i}: {scan.report.notes[0]}"
        )
        scans.append(scan)
    return scans


def _scan(
    scene: Scene,
    params: SynthParams,
    beam_seq: np.random.SeedSequence,
    return_seq: np.random.SeedSequence,
    progress: ProgressFn,
) -> Scan:
    """Cast the beams from the origin of ``scene``; the returns as a Scan at ``params.offset``."""
    grid = params.ray_grid()
    dirs = grid.directions(params.jitter, np.random.default_rng(beam_seq))
    rng = np.random.default_rng(return_seq)
    hits = cast(
        scene,
        grid,
        dirs,
        max_range=params.max_range_m,
        max_pairs=params.max_pairs,
        rng=rng,
        progress=scaled(progress, 0.05, 0.9),
    )
    found = detect(
        scene,
        hits,
        dirs,
        min_range=params.min_range_m,
        threshold=params.detection_threshold,
        dropout=params.dropout,
        range_noise=params.range_noise_m,
        rng=rng,
    )
    width = grid.shape[1]
    offset = np.asarray(params.offset, dtype=np.float64)
    pose = np.eye(4)
    pose[:3, 3] = offset
    no_hit = int(np.count_nonzero(hits.kind == NO_HIT))
    note = (
        f"{len(dirs)} beams at {params.step_v_deg:g}° × {params.step_h_deg:g}°, "
        f"{no_hit} without target within {params.max_range_m:g} m, "
        f"{found.lost_weak} too weak, {found.lost_random} dropped at random"
    )
    if params.inverted:
        note += "; inverted sweep, blind cone below (project with GridParams(inverted=True))"
    progress(1.0, "done")
    return Scan(
        xyz=found.xyz.astype(np.float32),
        offset=offset,
        pose=pose,
        intensity=np.round(found.intensity * INTENSITY_SCALE).astype(np.float32),
        labels=found.labels,
        fields={
            "row_index": (found.beam // width).astype(np.int32),
            "column_index": (found.beam % width).astype(np.int32),
        },
        schema=scene.schema,
        report=ReadReport(points_in_file=len(found.xyz), notes=[note]),
    )


def generate_scans(
    n: int,
    seed: int = 0,
    preset: str = "mangrove",
    params: SynthParams | None = None,
    progress: ProgressFn = no_progress,
) -> list[Scan]:
    """``n`` scans seeded ``seed``, ``seed + 1``, …: scan i is ``generate_scan(seed=seed + i)``."""
    if n < 1:
        raise ConfigError(f"number of scans must be >= 1, got {n}")
    return [
        generate_scan(preset, seed + i, params, scaled(progress, i / n, (i + 1) / n))
        for i in range(n)
    ]


def beam_count(params: SynthParams) -> int:
    """Number of beams a scan casts (H × W of the beam grid)."""
    h, w = params.ray_grid().shape
    return h * w
