"""The projected-scan folder that ``spherelabel project`` writes and training reads.

Layout of one folder (one scan on one grid):

    cube.npy          (C, H, W) float32 feature cube (channels named in the manifest)
    winner.npy        (H, W) int64 index of each pixel's nearest point; -1 = no point
    pixel.npy         (N, 2) int32 (row, col) of each point; -1 = outside the grid
    density.npy       (H, W) int32 points per pixel
    range.npy         (H, W) float32 range of the winning point (m); 0 = no point
    point_features.npy  (N, 8) float32 Stage 1's per-point features (nx ny nz l1 l2 l3
                      neighbor_count radius; NaN where invalid), reused by Stage 3; optional
    labels.png        (H, W) uint8 ground-truth class ids of the winning point; 0 = Void where no
                      point, 255 = not labelled (only when the scan has labels)
    schema.json       the class schema the labels refer to, in full (also under the manifest's
                      ``class_schema``), so training and evaluation need no ``--schema``
    correlation.json  Pearson correlation of the channels over valid pixels
    previews/         <stack>.png per stack, <channel>.png per map, density.png, labels.png
    manifest.json     every parameter that made the cube; written last

Every file is written atomically; ``manifest.json`` is removed first and written last, so a folder
with a manifest is complete.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .errors import ConfigError, ScanReadError
from .io.atomic import atomic_output
from .maps import CUBE_FORMAT, FeatureCube, correlation, density_map
from .projection import Projection
from .render import (
    colormap_lut,
    map_indices,
    read_png,
    render_labels,
    render_stack,
    write_png,
)
from .schemas import ClassSchema
from .stacks import resolve

if TYPE_CHECKING:
    from .features import PointFeatures

# The folder's file names (also the names of a scan's artefacts in the server's storage).
MANIFEST = "manifest.json"
CUBE = "cube.npy"
WINNER = "winner.npy"
PIXEL = "pixel.npy"
DENSITY = "density.npy"
RANGE = "range.npy"
POINT_FEATURES = "point_features.npy"
LABELS = "labels.png"
SCHEMA_FILE = "schema.json"
CORRELATION = "correlation.json"
ARRAYS = {"cube": CUBE, "winner": WINNER, "pixel": PIXEL, "density": DENSITY, "range": RANGE}
"""``ProjectedScan`` attribute -> file: the arrays every folder holds."""
POINT_FEATURE_COLUMNS = ("nx", "ny", "nz", "l1", "l2", "l3", "neighbor_count", "radius")


@dataclass
class ProjectedScan:
    """A loaded project folder (arrays as documented in the module docstring)."""

    cube: FeatureCube
    manifest: dict[str, Any]
    winner: np.ndarray
    pixel: np.ndarray
    density: np.ndarray
    range: np.ndarray
    labels: np.ndarray | None

    @property
    def valid(self) -> np.ndarray:
        """(H, W) bool, True where the pixel has a point."""
        return self.winner >= 0


def _save_npy(path: Path, array: np.ndarray) -> None:
    with atomic_output(path) as fh:
        np.save(fh, array, allow_pickle=False)


def _save_json(path: Path, data: dict[str, Any]) -> None:
    with atomic_output(path) as fh:
        fh.write(json.dumps(data, indent=2).encode("utf-8"))


def preview_names(manifest: dict[str, Any]) -> list[str]:
    """The previews of a cube with this manifest (labels aside): each stack, each channel, and
    density (from the point counts, whether or not the cube holds a density channel)."""
    channels = (c for c in manifest["channels"] if c != "density")
    return [*manifest["stacks"], *channels, "density"]


def preview_image(
    cube: FeatureCube, name: str, counts: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray | None]:
    """The preview ``name`` and its palette: a stack as RGB panels ((k·H, W, 3) uint8, no
    palette), a channel as (H, W) uint8 indices into plasma; "density" from the (H, W) integer
    points per pixel ``counts`` (density.npy), log-stretched."""
    if name in cube.manifest["stacks"]:
        return render_stack(cube.stack(name), cube.valid, normalise=resolve(name).is_raw), None
    if name == "density":
        if counts is None:
            raise ConfigError("the density preview needs the points per pixel")
        values = density_map(counts)
    else:
        values = cube.channel(name)
    return map_indices(values, cube.valid), colormap_lut("plasma")


def write_previews(
    folder: Path,
    cube: FeatureCube,
    projection: Projection,
    *,
    labels: np.ndarray | None = None,
    palette: np.ndarray | None = None,
) -> list[str]:
    """PNG previews (``preview_image``: each stack, each channel, density) and the labels.

    Rendered and encoded on a few threads (numpy and PIL's encoder release the GIL): a 1 M-point
    scan has ~35 previews, about a second of one core. A server renders them on demand instead
    (``server.services.layers``), so ingest writes none."""
    folder.mkdir(parents=True, exist_ok=True)
    jobs: list[tuple[str, Callable[[], tuple[np.ndarray, np.ndarray | None]]]] = [
        (name, partial(preview_image, cube, name, projection.density))
        for name in preview_names(cube.manifest)
    ]
    if labels is not None and palette is not None:
        jobs.append((LABELS.removesuffix(".png"), lambda: (render_labels(labels, palette), None)))

    def write(job: tuple[str, Callable[[], tuple[np.ndarray, np.ndarray | None]]]) -> str:
        name, render = job
        image, lut = render()
        write_png(folder / f"{name}.png", image, palette=lut)
        return f"{name}.png"

    with ThreadPoolExecutor(max_workers=min(4, os.cpu_count() or 1)) as pool:
        return list(pool.map(write, jobs))


def save_projected(
    directory: str | Path,
    cube: FeatureCube,
    projection: Projection,
    *,
    labels: np.ndarray | None = None,
    palette: np.ndarray | None = None,
    previews: bool = True,
    point_features: PointFeatures | None = None,
    schema: ClassSchema | None = None,
) -> Path:
    """Write one projected scan into ``directory`` (created if needed); returns the folder.

    Args:
        cube: the feature cube (its manifest is extended with the files written).
        projection: the projection the cube was built on.
        labels: (H, W) uint8 ground-truth mask (``maps.label_mask``) or None.
        palette: (256, 3) uint8 class colours for the labels preview (schema ``palette()``).
        previews: also write previews/*.png.
        point_features: the per-point features the cube was built from (point_features.npy).
        schema: the class schema of the labels, stored in full (schema.json, ``class_schema``).
    """
    folder = Path(directory)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / MANIFEST).unlink(missing_ok=True)
    arrays = {
        "cube": cube.data,
        "winner": projection.winner,
        "pixel": projection.pixel,
        "density": projection.density,
        "range": projection.winner_range,
    }
    files: dict[str, Any] = {}
    for name, array in arrays.items():
        _save_npy(folder / ARRAYS[name], array)
        files[ARRAYS[name]] = {"shape": list(array.shape), "dtype": str(array.dtype)}
    if point_features is not None:
        table = np.column_stack(
            [
                point_features.normals,
                point_features.eigenvalues,
                point_features.neighbor_count,
                point_features.radius,
            ]
        ).astype(np.float32)
        _save_npy(folder / POINT_FEATURES, table)
        files[POINT_FEATURES] = {
            "shape": list(table.shape),
            "dtype": "float32",
            "columns": list(POINT_FEATURE_COLUMNS),
        }
    if labels is not None:
        if labels.shape != projection.winner.shape or labels.dtype != np.uint8:
            raise ScanReadError(f"label mask must be {projection.winner.shape} uint8")
        write_png(folder / LABELS, labels)
        files[LABELS] = {"shape": list(labels.shape), "dtype": "uint8"}
    extra: dict[str, Any] = {}
    if schema is not None:
        extra["class_schema"] = schema.model_dump(mode="json")
        _save_json(folder / SCHEMA_FILE, extra["class_schema"])
        files[SCHEMA_FILE] = {}
    corr = correlation(cube)
    _save_json(folder / CORRELATION, {"channels": cube.channels, "matrix": corr.tolist()})
    files[CORRELATION] = {}
    if previews:
        names = write_previews(
            folder / "previews", cube, projection, labels=labels, palette=palette
        )
        files.update({f"previews/{n}": {} for n in names})
    cube.manifest.update(extra)
    _save_json(folder / MANIFEST, {**cube.manifest, "files": files})
    return folder


def load_projected(directory: str | Path, *, mmap: bool = False) -> ProjectedScan:
    """Read a folder written by ``save_projected``; ScanReadError if incomplete or inconsistent.

    ``mmap`` maps cube.npy read-only instead of reading it (large cubes, training loaders).
    """
    folder = Path(directory)
    manifest_path = folder / MANIFEST
    if not manifest_path.is_file():
        raise ScanReadError(
            "not a complete projected-scan folder (no manifest.json)",
            path=folder,
            hint="run `spherelabel project FILE --out DIR` again",
        )
    try:
        manifest = json.loads(manifest_path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise ScanReadError(f"unreadable manifest: {exc}", path=manifest_path) from exc
    if manifest.get("format") != CUBE_FORMAT:
        raise ScanReadError(
            f"manifest format {manifest.get('format')!r}, expected {CUBE_FORMAT}",
            path=manifest_path,
        )
    arrays: dict[str, np.ndarray] = {}
    for name in ARRAYS:
        path = folder / ARRAYS[name]
        try:
            arrays[name] = np.load(
                path, mmap_mode="r" if mmap and name == "cube" else None, allow_pickle=False
            )
        except (OSError, ValueError) as exc:
            raise ScanReadError(f"cannot read {path.name}: {exc}", path=folder) from exc
        expected = manifest.get("files", {}).get(ARRAYS[name], {}).get("shape")
        if list(arrays[name].shape) != expected:
            raise ScanReadError(
                f"{path.name} has shape {arrays[name].shape}, manifest says {expected}", path=folder
            )
    labels = read_png(folder / LABELS) if LABELS in manifest.get("files", {}) else None
    winner = arrays["winner"]
    cube = FeatureCube(arrays["cube"], list(manifest["channels"]), winner >= 0, manifest)
    return ProjectedScan(
        cube=cube,
        manifest=manifest,
        winner=winner,
        pixel=arrays["pixel"],
        density=arrays["density"],
        range=arrays["range"],
        labels=labels,
    )


def load_point_features(directory: str | Path) -> PointFeatures | None:
    """Stage 1's per-point features saved next to the cube, or None when the folder has none."""
    folder = Path(directory)
    path = folder / POINT_FEATURES
    try:
        manifest = json.loads((folder / MANIFEST).read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return None
    entry = manifest.get("files", {}).get(POINT_FEATURES)
    if entry is None or not path.is_file():
        return None
    try:
        table = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise ScanReadError(f"cannot read {POINT_FEATURES}: {exc}", path=folder) from exc
    if list(table.shape) != entry.get("shape"):
        raise ScanReadError(f"{POINT_FEATURES} has shape {table.shape}", path=folder)
    return unpack_point_features(table)


def unpack_point_features(table: np.ndarray) -> PointFeatures:
    """PointFeatures from an (N, 8) point_features.npy table (e.g. a stored ingest artefact)."""
    from .features import PointFeatures

    if table.ndim != 2 or table.shape[1] != len(POINT_FEATURE_COLUMNS):
        raise ScanReadError(f"{POINT_FEATURES} has shape {table.shape}, expected (N, 8)")
    eig = np.ascontiguousarray(table[:, 3:6], dtype=np.float32)
    return PointFeatures(
        normals=np.ascontiguousarray(table[:, 0:3], dtype=np.float32),
        eigenvalues=eig,
        neighbor_count=table[:, 6].astype(np.int32),
        valid=np.isfinite(eig[:, 2]),
        radius=np.ascontiguousarray(table[:, 7], dtype=np.float32),
    )


def projected_folders(data_dir: str | Path) -> list[Path]:
    """Projected-scan folders under ``data_dir`` (itself if it is one), sorted by name."""
    root = Path(data_dir)
    if (root / MANIFEST).is_file():
        return [root]
    if not root.is_dir():
        raise ConfigError("data folder not found", path=root)
    found = sorted(p.parent for p in root.glob(f"*/{MANIFEST}"))
    if not found:
        raise ConfigError(
            "no projected scan (folder with manifest.json) found",
            path=root,
            hint="create them with `spherelabel project`",
        )
    return found
