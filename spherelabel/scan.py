"""The in-memory scan: points, attributes, scanner pose and the report of how it was read.

Coordinates are kept as float32 *relative to* a float64 ``offset`` so that georeferenced scans
(10^5–10^6 m) keep millimetre precision: readers subtract the offset in float64 before casting.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from .errors import LabelError, ScanReadError

UNLABELLED = 255
"""Label id of a point or pixel nobody labelled yet (ignored in training); not Void (0)."""


@dataclass
class ReadReport:
    """What a reader did to the file's points (shown by ``spherelabel info``, stored on ingest)."""

    points_in_file: int = 0
    dropped_non_finite: int = 0
    notes: list[str] = field(default_factory=list)


@dataclass
class Scan:
    """One scanner position.

    Attributes:
        xyz: (N, 3) float32, world coordinates minus ``offset``.
        offset: (3,) float64 added to ``xyz`` to get world coordinates.
        pose: (4, 4) float64 scanner-to-world transform; translation = scanner position in world.
        pose_provenance: where ``pose`` came from: "file" (read from the file, or the file is in
            the scanner's own frame), "given" (by the user), "estimated" (from the points, see
            ``spherelabel.scanner_pose``); None while not settled (``resolve_scanner_pose``).
        pose_estimate: the estimate's numbers (``PositionEstimate.to_dict``) when estimated.
        intensity: (N,) float32 or None (raw units of the file).
        rgb: (N, 3) uint8 or None.
        labels: (N,) uint8 class ids in ``schema`` or None; 255 = not labelled.
        fields: extra per-point arrays of length N (return_number, row_index, column_index, …).
        name: scan name (file stem, or ``stem/scanK`` for multi-scan files).
        source: the file it came from.
        crs: coordinate reference system (WKT or EPSG string) when the file had one.
        schema: class-schema name that ``labels`` refer to, or None.
        report: what the reader dropped or noticed.
    """

    xyz: np.ndarray
    offset: np.ndarray = field(default_factory=lambda: np.zeros(3))
    pose: np.ndarray = field(default_factory=lambda: np.eye(4))
    pose_provenance: str | None = None
    pose_estimate: dict[str, Any] | None = None
    intensity: np.ndarray | None = None
    rgb: np.ndarray | None = None
    labels: np.ndarray | None = None
    fields: dict[str, np.ndarray] = field(default_factory=dict)
    name: str = "scan"
    source: str = ""
    crs: str | None = None
    schema: str | None = None
    report: ReadReport = field(default_factory=ReadReport)

    def __post_init__(self) -> None:
        self.xyz = np.ascontiguousarray(self.xyz, dtype=np.float32)
        self.offset = np.asarray(self.offset, dtype=np.float64).reshape(3)
        self.pose = np.asarray(self.pose, dtype=np.float64).reshape(4, 4)
        if self.pose_provenance not in (None, "file", "given", "estimated"):
            raise ScanReadError(f"unknown pose provenance {self.pose_provenance!r}")
        n = len(self.xyz)
        if self.xyz.ndim != 2 or self.xyz.shape[1] != 3:
            raise ScanReadError(f"xyz must be (N, 3), got {self.xyz.shape}", path=self.source)
        for key, arr in [("intensity", self.intensity), ("rgb", self.rgb), ("labels", self.labels)]:
            if arr is not None and len(arr) != n:
                err = LabelError if key == "labels" else ScanReadError
                raise err(f"{key} has {len(arr)} values for {n} points", path=self.source)
        for key, arr in self.fields.items():
            if len(arr) != n:
                raise ScanReadError(
                    f"field {key} has {len(arr)} values for {n} points", path=self.source
                )

    def __len__(self) -> int:
        return len(self.xyz)

    @property
    def scanner_position(self) -> np.ndarray:
        """(3,) float64 scanner position in world coordinates."""
        return self.pose[:3, 3].copy()

    def world_xyz(self) -> np.ndarray:
        """(N, 3) float64 world coordinates."""
        return self.xyz.astype(np.float64) + self.offset

    def scanner_xyz(self) -> np.ndarray:
        """(N, 3) float32 coordinates in the scanner's own frame (what projection needs).

        Computed as R^T (xyz - (t - offset)) in float64, so large offsets cost no precision.
        """
        rot = self.pose[:3, :3]
        shift = self.pose[:3, 3] - self.offset
        local = self.xyz.astype(np.float64) - shift
        # einsum, not @: a tall (N,3)x(3,3) product through multithreaded BLAS is 10x slower
        # when the cores are busy
        return np.ascontiguousarray(np.einsum("ij,jk->ik", local, rot).astype(np.float32))

    def with_pose(self, pose: np.ndarray, provenance: str | None = "given") -> Scan:
        """A copy with another scanner pose (4×4 scanner-to-world); points are unchanged."""
        return replace(
            self,
            pose=np.asarray(pose, dtype=np.float64),
            pose_provenance=provenance,
            pose_estimate=None,
        )

    def subset(self, index: np.ndarray) -> Scan:
        """A copy holding only the points selected by ``index`` (bool mask or int indices)."""

        def take(arr: np.ndarray | None) -> np.ndarray | None:
            return None if arr is None else arr[index]

        return replace(
            self,
            xyz=self.xyz[index],
            intensity=take(self.intensity),
            rgb=take(self.rgb),
            labels=take(self.labels),
            fields={k: v[index] for k, v in self.fields.items()},
            report=replace(self.report, notes=list(self.report.notes)),
        )
