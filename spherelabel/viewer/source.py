"""Where the viewer's scans come from: the ``ViewerSource`` interface and a folder implementation.

The viewer only asks a source for scan names and, per scan, a ``ViewerScan``: points, their
pixels, and *layers* to colour by. A storage-backed source (the server's storage layer) plugs in
by implementing the same two methods.

Layers are computed lazily (a zero-argument callable each, cached by ``ViewerScan``):

- pixel layers: (H, W, 3) uint8 images on the scan's grid — each feature group of the cube
  (IRZ, N3, CAP, PCA…), uncertainty maps (``mutual_info``, ``entropy``, ``confidence``…);
  a point takes its pixel's colour.
- label layers: (N,) uint8 per-point class ids (255 = none) — ``ground truth`` (the scan file's
  labels), ``current labels`` (the current mask back-projected, occlusion-aware),
  ``refined labels`` (Stage 3 on the current mask, computed on first use), ``pseudo-label``
  (the ensemble's mask back-projected).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np

from ..errors import ConfigError
from ..projection import GridParams
from ..schemas import ClassSchema

UNCERTAINTY_FILES = ("mutual_info", "entropy", "expected_entropy", "confidence")
"""``<name>.npy`` (H, W) float maps of a predictions folder shown as uncertainty layers."""
PSEUDO_PNG = "pseudo_label.png"


@dataclass
class ViewerScan:
    """One scan as the viewer sees it.

    Attributes:
        name: scan name.
        xyz: (N, 3) float32 scanner-frame points.
        pixel: (N, 2) int32 (row, col) of each point; -1 outside the grid.
        winner: (H, W) int64 nearest point of each pixel; -1 = no point.
        grid: the spherical grid.
        schema: the class schema of the label layers.
        pixel_layers: name -> callable giving an (H, W, 3) uint8 image.
        label_layers: name -> callable giving (N,) uint8 per-point labels (255 = none).
        background: layers slow to compute (back-projection, Stage 3): the viewer computes
            them in a background thread, never in a GUI callback.
    """

    name: str
    xyz: np.ndarray
    pixel: np.ndarray
    winner: np.ndarray
    grid: GridParams
    schema: ClassSchema
    pixel_layers: dict[str, Callable[[], np.ndarray]] = field(default_factory=dict)
    label_layers: dict[str, Callable[[], np.ndarray]] = field(default_factory=dict)
    background: set[str] = field(default_factory=set)
    _cache: dict[str, np.ndarray] = field(default_factory=dict, repr=False)

    @property
    def layer_names(self) -> list[str]:
        return [*self.label_layers, *self.pixel_layers]

    @property
    def valid(self) -> np.ndarray:
        """(H, W) bool, True where the pixel has a point."""
        return self.winner >= 0

    def is_label_layer(self, name: str) -> bool:
        return name in self.label_layers

    def is_ready(self, name: str) -> bool:
        """True when layer ``name`` is computed (or cheap enough to compute on the spot)."""
        return name in self._cache or name not in self.background

    def compute(self, name: str) -> None:
        """Compute and cache layer ``name`` (what the viewer's background thread calls)."""
        self._get(name)

    def _get(self, name: str) -> np.ndarray:
        if name not in self._cache:
            if name in self.label_layers:
                self._cache[name] = self.label_layers[name]()
            elif name in self.pixel_layers:
                self._cache[name] = self.pixel_layers[name]()
            else:
                raise ConfigError(
                    f"scan {self.name} has no layer {name!r}", hint=", ".join(self.layer_names)
                )
        return self._cache[name]

    def labels(self, name: str) -> np.ndarray:
        """(N,) uint8 labels of a label layer."""
        if name not in self.label_layers:
            raise ConfigError(f"{name!r} is not a label layer of {self.name}")
        return self._get(name)

    def point_colors(self, name: str) -> np.ndarray:
        """(N, 3) uint8 colour of every point under a layer; grey outside the grid."""
        if name in self.label_layers:
            return self.schema.palette()[self._get(name)]
        image = self._get(name)
        colors = np.full((len(self.xyz), 3), 128, dtype=np.uint8)
        inside = self.pixel[:, 0] >= 0
        colors[inside] = image[self.pixel[inside, 0], self.pixel[inside, 1]]
        return colors

    def pixel_image(self, name: str) -> np.ndarray:
        """(H, W, 3) uint8 image of a layer (label layers: the winners' labels via the palette)."""
        if name in self.pixel_layers:
            return self._get(name)
        mask = np.zeros(self.winner.shape, dtype=np.uint8)
        valid = self.valid
        mask[valid] = self._get(name)[self.winner[valid]]
        return self.schema.palette()[mask]


class ViewerSource(Protocol):
    """What the viewer reads scans from."""

    def scans(self) -> list[str]:
        """Names of the scans the source offers, sorted."""
        ...

    def load(self, name: str) -> ViewerScan:
        """One scan by name (ConfigError when unknown)."""
        ...


class FolderSource:
    """Scans from a folder of projected scans (``spherelabel project`` output).

    Args:
        data_dir: a projected-scan folder or a folder of them.
        masks_dir: annotators' masks (``<scan>.png``); default: each folder's ``labels.png``.
        predictions_dir: ensemble outputs per scan (``<scan>/pseudo_label.png``,
            ``<scan>/mutual_info.npy``…); default: the scan's own folder.
    """

    def __init__(
        self,
        data_dir: str | Path,
        *,
        masks_dir: str | Path | None = None,
        predictions_dir: str | Path | None = None,
    ) -> None:
        from ..export import projected_folders

        self.folders = {p.name: p for p in projected_folders(data_dir)}
        self.masks_dir = masks_dir
        self.predictions_dir = None if predictions_dir is None else Path(predictions_dir)

    def scans(self) -> list[str]:
        return sorted(self.folders)

    def load(self, name: str) -> ViewerScan:
        from ..backproject import back_project
        from ..export import current_mask, open_cloud
        from ..refine import RefineParams, stage3
        from ..render import read_png, render_rgb, render_uncertainty
        from ..stacks import RAW_GROUPS

        if name not in self.folders:
            raise ConfigError(f"no scan named {name!r}", hint=", ".join(self.scans()))
        cloud = open_cloud(self.folders[name])
        proj, scan, cube = cloud.projection, cloud.scan, cloud.projected.cube
        xyz = scan.scanner_xyz()
        view = ViewerScan(name, xyz, proj.pixel, proj.winner, proj.grid, cloud.schema)
        if scan.labels is not None:
            view.label_layers["ground truth"] = lambda: np.asarray(scan.labels, dtype=np.uint8)
        mask = current_mask(cloud, self.masks_dir)
        if mask is not None:
            cur = mask
            view.label_layers["current labels"] = lambda: back_project(cur, proj, xyz).labels
            view.label_layers["refined labels"] = lambda: (
                stage3(
                    cur,
                    proj,
                    xyz,
                    intensity=scan.intensity,
                    stage1=cloud.stage1_features(),
                    refine_params=RefineParams(void_id=cloud.schema.void),
                ).labels
            )
        view.background = {"current labels", "refined labels", "pseudo-label"}
        pred = cloud.folder if self.predictions_dir is None else self.predictions_dir / name
        if (pred / PSEUDO_PNG).is_file():
            pseudo = pred / PSEUDO_PNG
            view.label_layers["pseudo-label"] = lambda: (
                back_project(read_png(pseudo), proj, xyz).labels
            )
        for group, channels in cube.groups.items():
            idx = [cube.channels.index(c) for c in channels]
            raw = group in RAW_GROUPS

            def render(idx: list[int] = idx, raw: bool = raw) -> np.ndarray:
                return render_rgb(np.asarray(cube.data[idx]), cube.valid, normalise=raw)

            view.pixel_layers[group] = render
        for stem in UNCERTAINTY_FILES:
            path = pred / f"{stem}.npy"
            if path.is_file():

                def uncertainty(path: Path = path) -> np.ndarray:
                    return render_uncertainty(np.load(path), cube.valid)

                view.pixel_layers[stem] = uncertainty
        return view
