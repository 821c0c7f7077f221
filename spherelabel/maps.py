"""Per-pixel feature maps, their preprocessing and the feature cube (paper, Stage 1 and Table S1).

Every map is computed on the valid pixels only (those with a point; ``winner >= 0``) as flat
vectors and scattered into the (C, H, W) cube at the end, so the cost is a few gathers per channel.

Value conventions
- Raw maps (``IRZ_raw``: intensity in file units, range in m, world z in m) keep physical units;
  0 where no point.
- Every other map lies in [floor, 1] = [0.01, 1] on valid pixels and is 0 where no point, so 0
  always means "no return". A valid pixel whose point has no feature (too few neighbours) gets the
  floor value; a map that is constant over the valid pixels (no intensity in the file) is 1.0 there.
- Intensity and range: percentile stretch over valid pixels (``stretch_low_pct`` to
  ``stretch_high_pct``, clipped; percentiles estimated on the seeded ``fit_samples`` subsample when
  there are more valid pixels), then scaled to [floor, 1]. Z-inv: H = Z − Zmin, negated (the
  lowest point is brightest), stretched the same way. C.A.P: the paper's κ, A, P, stretched alike.
- N3: the normal's azimuth → hue, elevation → value, saturation 0.6 (HSV → RGB), then scaled into
  [floor, 1]. Normals are rotated into the world frame first, so "up" is world +z.
- PCA / MNF / ICA: first three components of IRZ + N3 + CAP (see ``components``), each stretched.

Per-pixel aggregation: the winning (nearest) point's value by default; with ``aggregate="mean"``
the mean over all points of the pixel (non-finite values ignored; normals averaged and
renormalised).
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import UTC, datetime
from importlib.metadata import version
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from . import __version__
from .components import LinearTransform, fit_ica, fit_mnf, fit_pca, neighbour_differences
from .errors import ConfigError
from .pixel_kernels import normals_to_rgb, stretch_into
from .progress import ProgressFn, no_progress
from .projection import Projection
from .scan import Scan
from .stacks import ALL_STACKS, BASE_SET, GROUPS, STATISTICAL, needed_groups, resolve, resolve_all

if TYPE_CHECKING:
    from .features import PointFeatures

CUBE_FORMAT = "spherelabel.feature-cube/1"


class MapParams(BaseModel):
    """How per-point values become maps (copied into every cube's manifest)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    aggregate: Literal["winner", "mean"] = Field(default="winner", description="per-pixel value")
    stretch_low_pct: float = Field(
        default=2.0, ge=0, lt=50, description="percentile mapped to floor"
    )
    stretch_high_pct: float = Field(
        default=98.0, gt=50, le=100, description="percentile mapped to 1"
    )
    floor: float = Field(default=0.01, gt=0, lt=1, description="lowest value of a valid pixel")
    n3_saturation: float = Field(default=0.6, ge=0, le=1, description="HSV saturation of N3")
    fit_samples: int = Field(
        default=50_000, ge=100, description="valid pixels sampled for the fits and percentiles"
    )
    seed: int = Field(default=0, description="seed of the fit subsample and of FastICA")
    ica_max_iter: int = Field(default=400, ge=1)
    ica_tol: float = Field(default=1e-4, gt=0)
    mnf_ridge: float = Field(default=1e-6, ge=0, description="noise-covariance ridge, relative")


@dataclass
class FeatureCube:
    """All channels of one scan on one grid.

    Attributes:
        data: (C, H, W) float32 channel values (conventions in the module docstring).
        channels: C channel names (``stacks.GROUPS`` lists them by group).
        valid: (H, W) bool, True where the pixel has a point.
        manifest: JSON-ready dict: channels, groups, stacks, every parameter, source, notes.
    """

    data: np.ndarray
    channels: list[str]
    valid: np.ndarray
    manifest: dict[str, Any]

    @property
    def groups(self) -> dict[str, list[str]]:
        """Group code -> its three channel names (only groups held by the cube)."""
        return dict(self.manifest["groups"])

    @property
    def stack_names(self) -> list[str]:
        return list(self.manifest["stacks"])

    def channel(self, name: str) -> np.ndarray:
        """(H, W) float32 view of one channel."""
        if name not in self.channels:
            raise ConfigError(
                f"feature cube has no channel {name!r}", hint=", ".join(self.channels)
            )
        return self.data[self.channels.index(name)]

    def stack(self, name: str) -> np.ndarray:
        """(3k, H, W) float32 channels of a stack (any name ``stacks.resolve`` accepts)."""
        wanted = resolve(name)
        missing = [g for g in wanted.groups if g not in self.manifest["groups"]]
        if missing:
            raise ConfigError(
                f"feature cube lacks group(s) {', '.join(missing)} of stack {wanted.name}",
                hint=f"rebuild it with --stack {wanted.name}",
            )
        return self.data[[self.channels.index(c) for c in wanted.channels]]


class _Pixels:
    """Gathers per-point values onto the valid pixels (flat vectors of length Nv)."""

    def __init__(self, projection: Projection, mean: bool) -> None:
        h, w = projection.grid.shape
        self.shape = (h, w)
        flat_winner = projection.winner.reshape(-1)
        self.valid_idx = np.flatnonzero(flat_winner >= 0)
        self.winner = flat_winner[self.valid_idx]
        self.mean = mean
        if mean:
            self.points = np.flatnonzero(projection.inside)
            pix = projection.pixel[self.points].astype(np.int64)
            slot = np.full(h * w, -1, dtype=np.int64)
            slot[self.valid_idx] = np.arange(len(self.valid_idx))
            self.slot = slot[pix[:, 0] * w + pix[:, 1]]

    def __len__(self) -> int:
        return len(self.valid_idx)

    def take(self, values: np.ndarray) -> np.ndarray:
        """(N,) or (N, K) per-point values -> (Nv, K) float32 per valid pixel (NaN: no value)."""
        v = values.reshape(len(values), -1)
        if not self.mean:
            return v[self.winner].astype(np.float32)
        v = v[self.points].astype(np.float64)
        finite = np.isfinite(v)
        out = np.empty((len(self), v.shape[1]), dtype=np.float32)
        for k in range(v.shape[1]):
            count = np.bincount(self.slot, weights=finite[:, k], minlength=len(self))
            total = np.bincount(
                self.slot, weights=np.where(finite[:, k], v[:, k], 0.0), minlength=len(self)
            )
            with np.errstate(invalid="ignore", divide="ignore"):
                out[:, k] = np.where(count > 0, total / count, np.nan)
        return out


def stretch(
    x: np.ndarray,
    params: MapParams,
    name: str,
    notes: list[str],
    probe: np.ndarray | None = None,
) -> np.ndarray:
    """(Nv,) values of the valid pixels -> (Nv,) float32 in [floor, 1] (percentile stretch).

    ``probe`` (indices into ``x``) is a random subsample the percentiles are estimated on (a 50 k
    sample puts the 2 % point within ~0.1 % of rank: 15x less work on a full grid); None: all.
    Non-finite values get ``floor``; a constant map gets 1.0. Both leave a note.
    """
    x = np.asarray(x, dtype=np.float32)
    sample = x if probe is None else x[probe]
    sample = sample[np.isfinite(sample)]
    pct = [params.stretch_low_pct, params.stretch_high_pct]
    lo, hi = np.percentile(sample, pct) if sample.size else (0.0, 0.0)
    if not hi > lo:  # the sample may miss the few distinct values: look at every pixel
        good = x[np.isfinite(x)]
        if good.size == 0:
            notes.append(f"{name}: no finite value on any valid pixel; map set to {params.floor}")
            return np.full(x.shape, params.floor, dtype=np.float32)
        lo, hi = float(good.min()), float(good.max())
    if not hi > lo:
        notes.append(f"{name}: constant ({lo:.6g}) over the valid pixels; map set to 1.0")
        return np.where(np.isfinite(x), np.float32(1.0), np.float32(params.floor))
    out = np.empty(x.shape, dtype=np.float32)
    bad = stretch_into(x, float(lo), float(hi), params.floor, out)
    if bad:
        notes.append(f"{name}: {bad} valid pixels without a value set to {params.floor}")
    return out


def normals_rgb(
    normals: np.ndarray,
    params: MapParams,
    rotation: np.ndarray | None = None,
) -> np.ndarray:
    """(Nv, 3) normals (NaN allowed) -> (Nv, 3) float32 N3 pseudo-RGB in [floor, 1].

    The normals are rotated by ``rotation`` (3, 3) (scanner to world; None: identity) and
    renormalised; hue = azimuth atan2(ny, nx) / 2π, value = (elevation + π/2) / π, saturation
    fixed (HSV -> RGB). Missing or zero-length normals get the floor value.
    """
    rot = np.eye(3) if rotation is None else np.asarray(rotation, dtype=np.float64)
    out = np.empty((len(normals), 3), dtype=np.float32)
    normals_to_rgb(
        np.asarray(normals, dtype=np.float32), rot, params.n3_saturation, params.floor, out
    )
    return out


def _subsample(n: int, params: MapParams) -> np.ndarray | None:
    """Sorted seeded random subsample of ``fit_samples`` of n valid pixels; None if n is smaller."""
    if n <= params.fit_samples:
        return None
    rng = np.random.default_rng(params.seed)
    return np.sort(rng.choice(n, params.fit_samples, replace=False))


def _components(
    base: np.ndarray,
    pixels: _Pixels,
    params: MapParams,
    wanted: frozenset[str],
    probe: np.ndarray | None,
) -> dict[str, LinearTransform]:
    """Fit the wanted statistical transforms on the ``probe`` subsample of the (Nv, 9) base set."""
    sample = np.arange(len(base)) if probe is None else probe
    fits: dict[str, LinearTransform] = {}
    x = base[sample]
    if "PCA" in wanted:
        fits["PCA"] = fit_pca(x)
    if "MNF" in wanted:
        diffs = neighbour_differences(base, pixels.valid_idx, pixels.shape, sample)
        fits["MNF"] = fit_mnf(x, diffs, ridge=params.mnf_ridge)
    if "ICA" in wanted:
        fits["ICA"] = fit_ica(x, seed=params.seed, max_iter=params.ica_max_iter, tol=params.ica_tol)
    return fits


MIN_PIXELS_FOR_COMPONENTS = 16


def build_cube(
    scan: Scan,
    projection: Projection,
    features: PointFeatures,
    stacks: list[str] | tuple[str, ...] = ALL_STACKS,
    params: MapParams = MapParams(),  # noqa: B008 - frozen model, safe as a default
    *,
    feature_params: BaseModel | None = None,
    source_sha256: str | None = None,
    progress: ProgressFn = no_progress,
) -> FeatureCube:
    """The feature cube of ``scan`` holding every channel the named ``stacks`` need.

    Args:
        scan: the scan (intensity, world z and pose are read from it).
        projection: its projection (``project(scan.scanner_xyz(), grid)``).
        features: per-point features of ``scan.scanner_xyz()`` (normals in the scanner frame).
        stacks: stack names (``stacks.resolve``); unknown -> ConfigError.
        params: map parameters.
        feature_params: the parameters ``features`` were computed with (for the manifest).
        source_sha256: checksum of the source file (for the manifest; no I/O here).
    """
    resolved = resolve_all(list(stacks))
    out_groups = needed_groups(resolved)
    todo = set(out_groups) | (set(BASE_SET) if STATISTICAL & set(out_groups) else set())
    if not len(projection.inside) == len(features) == len(scan):
        raise ConfigError(
            f"scan has {len(scan)} points, projection {len(projection.inside)}, "
            f"features {len(features)}: they must come from the same scan"
        )
    pixels = _Pixels(projection, params.aggregate == "mean")
    probe = _subsample(len(pixels), params)
    notes: list[str] = []
    values: dict[str, np.ndarray] = {}
    intensity = scan.intensity
    if intensity is None or not np.any(intensity != intensity.flat[0]):
        what = "absent" if intensity is None else f"constant ({float(intensity.flat[0]):g})"
        notes.append(f"intensity {what} in the scan: intensity maps are constant")
        intensity = np.zeros(len(scan), dtype=np.float32) if intensity is None else intensity
    z_rel = scan.xyz[:, 2]
    irz = pixels.take(np.stack([intensity.astype(np.float32), projection.range_m, z_rel], axis=1))
    progress(0.1, "maps: intensity, range, z")
    if "IRZ_raw" in todo:
        raw = np.nan_to_num(irz, nan=0.0).copy()
        raw[:, 2] += np.float32(scan.offset[2])
        values.update(zip(GROUPS["IRZ_raw"], raw.T, strict=True))
    if "IRZ" in todo:
        z = irz[:, 2]
        z_inv = -(z - np.nanmin(z)) if np.isfinite(z).any() else z
        for name, column in zip(GROUPS["IRZ"], (irz[:, 0], irz[:, 1], z_inv), strict=True):
            values[name] = stretch(column, params, name, notes, probe)
    if "N3" in todo:
        rgb = normals_rgb(pixels.take(features.normals), params, scan.pose[:3, :3])
        values.update(zip(GROUPS["N3"], rgb.T, strict=True))
    if "CAP" in todo:
        cap = pixels.take(features.cap())
        for name, column in zip(GROUPS["CAP"], cap.T, strict=True):
            values[name] = stretch(column, params, name, notes, probe)
    progress(0.4, "maps: statistical stacks")
    stats: dict[str, Any] = {}
    wanted = STATISTICAL & todo
    if wanted and len(pixels) < MIN_PIXELS_FOR_COMPONENTS:
        notes.append(f"only {len(pixels)} valid pixels: {', '.join(sorted(wanted))} set to 1.0")
        for code in wanted:
            values.update((name, np.ones(len(pixels), np.float32)) for name in GROUPS[code])
    elif wanted:
        base = np.stack([values[c] for g in BASE_SET for c in GROUPS[g]], axis=1)
        for code, fit in _components(base, pixels, params, wanted, probe).items():
            stats[code] = {
                **fit.info,
                "fit_pixels": len(pixels) if probe is None else len(probe),  # seeded sample
                "mean": fit.mean.tolist(),
                "matrix": fit.matrix.tolist(),
            }
            for name, column in zip(GROUPS[code], fit.apply(base).T, strict=True):
                values[name] = stretch(column, params, name, notes, probe)
    progress(0.9, "maps: cube")
    channels = [c for g in out_groups for c in GROUPS[g]]
    h, w = projection.grid.shape
    data = np.zeros((len(channels), h * w), dtype=np.float32)
    for i, name in enumerate(channels):
        data[i, pixels.valid_idx] = values[name]
    manifest = _manifest(
        scan, projection, resolved, out_groups, channels, params, feature_params, source_sha256
    )
    manifest.update(statistics=stats, notes=notes + list(scan.report.notes))
    progress(1.0, "maps: done")
    valid = np.zeros(h * w, dtype=bool)
    valid[pixels.valid_idx] = True
    return FeatureCube(data.reshape(-1, h, w), channels, valid.reshape(h, w), manifest)


def _manifest(
    scan: Scan,
    projection: Projection,
    resolved: list[Any],
    out_groups: list[str],
    channels: list[str],
    params: MapParams,
    feature_params: BaseModel | None,
    source_sha256: str | None,
) -> dict[str, Any]:
    h, w = projection.grid.shape
    return {
        "format": CUBE_FORMAT,
        "shape": [len(channels), h, w],
        "dtype": "float32",
        "channels": channels,
        "groups": {g: list(GROUPS[g]) for g in out_groups},
        "stacks": {s.name: list(s.groups) for s in resolved},
        "void_value": 0.0,
        "value_range": {"IRZ_raw": "physical units", "other": [params.floor, 1.0]},
        "valid_pixels": int(np.count_nonzero(projection.winner >= 0)),
        "grid": projection.grid.model_dump(),
        "features": None if feature_params is None else feature_params.model_dump(),
        "maps": params.model_dump(),
        "source": {
            "file": scan.source,
            "name": scan.name,
            "sha256": source_sha256,
            "points": len(scan),
            "points_on_grid": int(np.count_nonzero(projection.inside)),
            "crs": scan.crs,
            "schema": scan.schema,
            "offset": scan.offset.tolist(),
            "pose": scan.pose.tolist(),
            "pose_provenance": scan.pose_provenance,
            "pose_estimate": scan.pose_estimate,
        },
        "off_grid": projection.off_grid_summary(),
        "software": {
            "spherelabel": __version__,
            "numpy": np.__version__,
            "scipy": version("scipy"),
            "scikit-learn": version("scikit-learn"),
        },
        "created_utc": datetime.now(UTC).isoformat(timespec="seconds"),
    }


def correlation(cube: FeatureCube) -> np.ndarray:
    """(C, C) float64 Pearson correlation of the cube's channels over its valid pixels.

    Symmetric with a unit diagonal; a channel constant over the valid pixels correlates 0 with all
    others (its correlation is undefined).
    """
    x = cube.data.reshape(len(cube.channels), -1)[:, cube.valid.reshape(-1)]
    x = x - x.mean(axis=1, keepdims=True)
    cov = (x @ x.T).astype(np.float64)
    std = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    scale = np.outer(std, std)
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = np.where(scale > 0, cov / scale, 0.0)
    corr = np.clip((corr + corr.T) / 2, -1.0, 1.0)
    np.fill_diagonal(corr, 1.0)
    return corr


def label_mask(projection: Projection, labels: np.ndarray) -> np.ndarray:
    """(H, W) uint8 ground-truth mask: the winning point's label; 0 (Void) where no point.

    ``labels``: (N,) uint8 per-point class ids, 255 = not labelled (kept as 255).
    """
    winner = projection.winner
    mask = np.zeros(winner.shape, dtype=np.uint8)
    has = winner >= 0
    mask[has] = labels[winner[has]]
    return mask


def density_map(counts: np.ndarray, params: MapParams = MapParams()) -> np.ndarray:  # noqa: B008
    """(H, W) float32 log(1 + points per pixel), stretched to [floor, 1]; 0 where no point.

    ``counts``: (H, W) integer points per pixel (``Projection.density``, density.npy)."""
    flat = np.asarray(counts).reshape(-1)
    idx = np.flatnonzero(flat > 0)
    out = np.zeros(flat.shape, dtype=np.float32)
    out[idx] = stretch(np.log1p(flat[idx].astype(np.float64)), params, "density", [])
    return out.reshape(np.shape(counts))
