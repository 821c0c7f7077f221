"""Where a report's inputs come from: a ``ReportSource`` (folders, or a server project).

``build_report`` only talks to the ``ReportSource`` protocol: the scans (projected arrays, ground
truth, predictions, refined masks and Stage-3 summaries), their points when the scan files can be
read, and the annotation events. ``FolderSource`` reads the folders the CLI writes:

- ``data``: projected scans (``spherelabel project``; labels.png is the ground truth);
- ``pred``: ``spherelabel predict`` output, ``<scan>/pseudo_label.png``, ``mi.npy``,
  ``entropy.npy``, ``confidence.npy``;
- ``refined``: ``spherelabel export`` output, ``<scan>_refined.png`` and ``<scan>_stage3.json``;
- ``events``: an export of the annotation events (JSON or CSV, see ``effort.read_events``).

A server project (``spherelabel report --project NAME``) is another implementation, built in
``server.report_source`` from the database and the storage layer. ``spherelabel`` never imports
``server``: the server's CLI module registers a factory in ``registry`` when the console script
composes its commands, and ``registry.open_project_source`` calls it.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, Protocol

import numpy as np

from ..errors import ConfigError, SphereLabelError
from ..projected import MANIFEST, ProjectedScan, load_projected, projected_folders
from ..schemas import ClassSchema, load_schema
from .effort import EffortEvent, read_events


@dataclass
class Prediction:
    """An ensemble's outputs on one scan: (H, W) uint8 labels and float32 maps (None if absent)."""

    pseudo_label: np.ndarray
    mutual_info: np.ndarray | None
    entropy: np.ndarray | None
    confidence: np.ndarray | None


@dataclass
class Refined:
    """Stage 3 of one scan: the refined (H, W) uint8 mask and the JSON summary of the export."""

    mask: np.ndarray | None
    summary: dict[str, Any]


@dataclass
class Points:
    """A scan's points: (N, 3) float32 scanner-frame xyz and (N,) uint8 labels or None."""

    xyz: np.ndarray
    labels: np.ndarray | None


@dataclass
class ScanRecord:
    """Everything the report knows about one scan."""

    name: str
    projected: ProjectedScan
    correlation: dict[str, Any] | None
    prediction: Prediction | None
    refined: Refined | None


Missing = Literal["pred", "refined", "events", "correlation"]
"""Inputs whose absence a section reports (``ReportSource.missing`` says what to do)."""


class ReportSource(Protocol):
    """What ``build_report`` reads; see the module docstring."""

    @property
    def title(self) -> str: ...

    @property
    def schema(self) -> ClassSchema: ...

    def scans(self) -> Iterator[ScanRecord]: ...

    def points(self, record: ScanRecord) -> Points | None:
        """The scan's points, or None when they cannot be read (the report then says so)."""
        ...

    def events(self) -> list[EffortEvent]: ...

    def describe(self) -> dict[str, str]:
        """Where the inputs came from (shown in the report)."""
        ...

    def missing(self, what: Missing) -> str:
        """What to do when the report has no ``what`` (shown in place of that section)."""
        ...


FOLDER_HINTS: dict[Missing, str] = {
    "pred": "No predictions: pass --pred DIR (`spherelabel predict` output).",
    "refined": "No refined labels: pass --refined DIR (`spherelabel export` output).",
    "events": "No annotation events: pass --events FILE (a JSON or CSV export of the events).",
    "correlation": "No correlation.json in the projected folders.",
}


def _npy(path: Path) -> np.ndarray | None:
    return np.load(path, allow_pickle=False) if path.is_file() else None


class FolderSource:
    """A ``ReportSource`` over the CLI's folders (see the module docstring)."""

    def __init__(
        self,
        data: str | Path,
        *,
        pred: str | Path | None = None,
        refined: str | Path | None = None,
        events: str | Path | None = None,
        schema: str | None = None,
        read_points: bool = True,
    ) -> None:
        self.data = Path(data)
        self.pred = None if pred is None else Path(pred)
        self.refined = None if refined is None else Path(refined)
        self.events_path = None if events is None else Path(events)
        self.read_points = read_points
        self._folders = projected_folders(self.data)
        for option, path in (("--pred", self.pred), ("--refined", self.refined)):
            if path is not None and not path.is_dir():
                raise ConfigError(f"{option} folder not found", path=path)
        if self.events_path is not None and not self.events_path.is_file():
            raise ConfigError("events file not found", path=self.events_path)
        self._schema = load_schema(schema or self._manifest_schema())

    def _manifest_schema(self) -> str:
        from ..schemas import DEFAULT_SCHEMA

        names = set()
        for folder in self._folders:
            manifest = json.loads((folder / MANIFEST).read_text(encoding="utf-8"))
            names.add(manifest.get("source", {}).get("schema"))
        names.discard(None)
        if len(names) > 1:
            raise ConfigError(
                f"the scans use several class schemas {sorted(names)}", hint="--schema"
            )
        return names.pop() if names else DEFAULT_SCHEMA

    @property
    def title(self) -> str:
        return f"SphereLabel report: {self.data.resolve().name}"

    @property
    def schema(self) -> ClassSchema:
        return self._schema

    def describe(self) -> dict[str, str]:
        out = {"data": str(self.data)}
        for key, path in (("pred", self.pred), ("refined", self.refined)):
            if path is not None:
                out[key] = str(path)
        if self.events_path is not None:
            out["events"] = str(self.events_path)
        return out

    def missing(self, what: Missing) -> str:
        return FOLDER_HINTS[what]

    def scans(self) -> Iterator[ScanRecord]:
        for folder in self._folders:
            projected = load_projected(folder, mmap=True)
            corr_path = folder / "correlation.json"
            corr = json.loads(corr_path.read_text()) if corr_path.is_file() else None
            yield ScanRecord(
                folder.name, projected, corr, self._prediction(folder.name), self._refined(folder)
            )

    def _prediction(self, name: str) -> Prediction | None:
        from ..render import read_png

        if self.pred is None:
            return None
        folder = self.pred / name
        png = folder / "pseudo_label.png"
        if not png.is_file():
            return None
        return Prediction(
            read_png(png),
            _npy(folder / "mi.npy"),
            _npy(folder / "entropy.npy"),
            _npy(folder / "confidence.npy"),
        )

    def _refined(self, folder: Path) -> Refined | None:
        from ..render import read_png

        if self.refined is None:
            return None
        summary_path = self.refined / f"{folder.name}_stage3.json"
        if not summary_path.is_file():
            return None
        mask_path = self.refined / f"{folder.name}_refined.png"
        mask = read_png(mask_path) if mask_path.is_file() else None
        return Refined(mask, json.loads(summary_path.read_text(encoding="utf-8")))

    def points(self, record: ScanRecord) -> Points | None:
        """The points of the scan file the manifest names (checked against pixel.npy)."""
        if not self.read_points:
            return None
        from ..export import open_cloud

        folder = next(f for f in self._folders if f.name == record.name)
        try:
            cloud = open_cloud(folder)
        except SphereLabelError:
            return None
        return Points(cloud.scan.scanner_xyz(), cloud.scan.labels)

    def events(self) -> list[EffortEvent]:
        return [] if self.events_path is None else read_events(self.events_path)
