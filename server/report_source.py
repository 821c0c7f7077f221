"""A server project as a ``spherelabel.report`` source: ``spherelabel report --project NAME``.

Read-only over the database and the storage of one data dir (``Settings``):

- scans: the project's ready scans; their stored projected-folder artefacts (cube.npy, winner.npy,
  manifest.json, correlation.json, ...) are linked into a scratch folder and loaded with
  ``spherelabel.projected.load_projected``, as a ``spherelabel project`` folder would be;
- labels (the report's truth): the newest label version that is not a 3D refinement, so that a
  refinement is scored against the labels it started from; none: the ingest's ground truth
  (labels.png) if the scan file had labels;
- predictions: the active model version's (none while no version is active);
- refined: the newest ``refined`` label version; its class histograms before/after are the
  pixel counts of its parent version and of itself;
- points: the stored scan file; its own labels, else each point takes its pixel's label;
- events: the ``annotation_events`` of the project's scans, with the annotators' names.

Nothing is migrated or written, apart from the storage folders ``Storage`` creates.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import sqlalchemy as sa
from sqlalchemy.exc import OperationalError, ProgrammingError
from sqlalchemy.orm import Session

from spherelabel.errors import ConfigError, SphereLabelError
from spherelabel.projected import load_projected
from spherelabel.report.effort import EffortEvent
from spherelabel.report.source import Missing, Points, Prediction, Refined, ScanRecord
from spherelabel.scan import UNLABELLED
from spherelabel.schemas import ClassSchema

from .db import (
    AnnotationEvent,
    Artefact,
    LabelSource,
    LabelVersion,
    ModelStatus,
    ModelVersion,
    Project,
    Scan,
    ScanStatus,
    User,
)
from .db import Prediction as PredictionRow
from .db.session import Database
from .services.labels import load_mask
from .settings import Settings, get_settings
from .source_files import link_source, read_source_scan
from .storage import Storage


@dataclass
class _ScanRow:
    """What one scan contributes, read in the first pass (blob names, no arrays)."""

    id: int
    name: str
    source_name: str
    source_format: str
    source_sha256: str
    source_index: int
    artefacts: dict[str, str]  # artefact name -> blob sha256
    labels: LabelVersion | None
    refined: LabelVersion | None
    refined_parent: LabelVersion | None
    prediction: dict[str, str]  # map name -> blob sha256 of the active model's prediction


class ProjectSource:
    """A ``ReportSource`` over one project of the database (see the module docstring)."""

    def __init__(
        self, settings: Settings, name: str, *, read_points: bool = True, work: Path
    ) -> None:
        self.settings = settings
        self.read_points = read_points
        self._work = work
        self._check_database(settings)
        self.storage = Storage(settings.data_dir)
        db = Database.from_settings(settings)
        try:
            with db.session_factory() as session:
                self._read(session, name)
        except (OperationalError, ProgrammingError) as exc:
            raise ConfigError(
                f"cannot read the database: {str(exc.orig).splitlines()[0]}",
                hint="is it a SphereLabel database? `spherelabel db upgrade` creates the tables",
            ) from None
        finally:
            db.dispose()

    @staticmethod
    def _check_database(settings: Settings) -> None:
        if settings.database_missing:
            raise ConfigError(
                "no SphereLabel database in the data dir",
                path=settings.data_dir / "spherelabel.db",
                hint="--data-dir DIR (or SPHERELABEL_DATA_DIR) names the server's data dir",
            )

    # -- the one pass over the database ------------------------------------------------------
    def _read(self, session: Session, name: str) -> None:
        project = session.scalar(sa.select(Project).where(Project.name == name))
        if project is None:
            known = sorted(session.scalars(sa.select(Project.name)))
            raise ConfigError(
                f"no project named {name!r}",
                hint=f"projects: {', '.join(known)}" if known else "the database has no project",
            )
        self.project_name = project.name
        self._schema = ClassSchema.model_validate(project.class_schema)
        scans = list(
            session.scalars(
                sa.select(Scan)
                .where(Scan.project_id == project.id, Scan.status == ScanStatus.ready)
                .order_by(Scan.name)
            )
        )
        if not scans:
            raise ConfigError(
                f"project {name!r} has no ready scan to report on",
                hint="upload scans and wait for their ingest jobs",
            )
        self.model = session.scalar(
            sa.select(ModelVersion).where(
                ModelVersion.project_id == project.id, ModelVersion.status == ModelStatus.active
            )
        )
        self._rows = [self._scan_row(session, s) for s in scans]
        users = _pairs(session, sa.select(User.id, User.name))
        names = {s.id: s.name for s in scans}
        rows = session.scalars(
            sa.select(AnnotationEvent)
            .where(AnnotationEvent.scan_id.in_(list(names)))
            .order_by(AnnotationEvent.id)
        )
        self._events = [
            EffortEvent(
                scan=names[e.scan_id],
                user=users.get(e.user_id, "unknown") if e.user_id is not None else "unknown",
                pixels=int(e.pixels_changed),
                seconds=float(e.active_seconds),
                tool=e.tool,
                created_at=e.created_at.isoformat() if e.created_at else "",
            )
            for e in rows
        ]

    def _scan_row(self, session: Session, scan: Scan) -> _ScanRow:
        arts = _pairs(
            session,
            sa.select(Artefact.name, Artefact.sha256).where(
                Artefact.scan_id == scan.id, Artefact.prediction_id.is_(None)
            ),
        )
        versions = sa.select(LabelVersion).where(LabelVersion.scan_id == scan.id)
        newest = versions.order_by(LabelVersion.version.desc()).limit(1)
        labels = session.scalar(newest.where(LabelVersion.source != LabelSource.refined))
        refined = session.scalar(newest.where(LabelVersion.source == LabelSource.refined))
        parent = None
        if refined is not None and refined.parent_version is not None:
            parent = session.scalar(versions.where(LabelVersion.version == refined.parent_version))
        prediction: dict[str, str] = {}
        if self.model is not None:
            pred_id = session.scalar(
                sa.select(PredictionRow.id).where(
                    PredictionRow.scan_id == scan.id,
                    PredictionRow.model_version_id == self.model.id,
                )
            )
            if pred_id is not None:
                prediction = _pairs(
                    session,
                    sa.select(Artefact.name, Artefact.sha256).where(
                        Artefact.prediction_id == pred_id
                    ),
                )
        return _ScanRow(
            scan.id,
            scan.name,
            scan.source_name,
            scan.source_format,
            scan.source_sha256,
            scan.source_index,
            arts,
            labels,
            refined,
            parent,
            prediction,
        )

    # -- ReportSource ------------------------------------------------------------------------
    @property
    def title(self) -> str:
        return f"SphereLabel report: project {self.project_name}"

    @property
    def schema(self) -> ClassSchema:
        return self._schema

    def describe(self) -> dict[str, str]:
        n = len(self._rows)
        labelled = sum(r.labels is not None for r in self._rows)
        predicted = sum(bool(r.prediction) for r in self._rows)
        model = "none active" if self.model is None else f"version {self.model.version}"
        out = {
            "project": self.project_name,
            "database": _safe_url(self.settings),
            "data dir": str(self.settings.data_dir),
            "ready scans": str(n),
            "scans with label versions": f"{labelled} of {n}",
            "model": model,
            "scans with its predictions": f"{predicted} of {n}",
            "scans with refined labels": f"{sum(r.refined is not None for r in self._rows)}",
            "annotation events": str(len(self._events)),
        }
        missing = self.missing_inputs()
        if missing:
            out["missing"] = "; ".join(missing)
        return out

    def missing_inputs(self) -> list[str]:
        """What the project lacks so far, in words (shown in the overview)."""
        out = []
        if not any(r.labels is not None for r in self._rows):
            out.append("no label versions (no ground truth: no segmentation scores)")
        if self.model is None:
            out.append("no active model version (no predictions)")
        elif not any(r.prediction for r in self._rows):
            out.append(f"model version {self.model.version} has predicted no scan")
        if not self._events:
            out.append("no annotation events")
        return out

    def missing(self, what: Missing) -> str:
        if what == "pred":
            if self.model is None:
                return "No predictions: the project has no active model version yet."
            v = self.model.version
            return f"No predictions of the active model version {v} on scans with labels."
        if what == "refined":
            return "No refined labels: no scan has a `refined` label version (3D refinement) yet."
        if what == "events":
            return "No annotation events: nobody has saved an edit in this project yet."
        return "No correlation.json among the scans' artefacts (ingested before it existed)."

    def scans(self) -> Iterator[ScanRecord]:
        for row in self._rows:
            folder = self._folder(row)
            projected = load_projected(folder, mmap=True)
            labels = self._labels(row, projected.labels)
            projected = replace(projected, labels=labels)
            corr_path = folder / "correlation.json"
            corr = json.loads(corr_path.read_text("utf-8")) if corr_path.is_file() else None
            yield ScanRecord(row.name, projected, corr, self._prediction(row), self._refined(row))

    def _folder(self, row: _ScanRow) -> Path:
        """The scan's artefacts as a projected folder: links to the blobs under their names."""
        folder = self._work / f"scan{row.id}"
        if folder.is_dir():
            return folder
        folder.mkdir(parents=True)
        for name, sha in row.artefacts.items():
            relative = Path(name)
            if relative.is_absolute() or ".." in relative.parts:
                continue  # the workers name artefacts, but never link outside the folder
            target = folder / relative
            target.parent.mkdir(parents=True, exist_ok=True)
            os.symlink(self.storage.path(sha), target)
        return folder

    def _labels(self, row: _ScanRow, ingested: np.ndarray | None) -> np.ndarray | None:
        if row.labels is None:
            return ingested
        return load_mask(self.storage, row.labels)

    def _prediction(self, row: _ScanRow) -> Prediction | None:
        if "pseudo_label" not in row.prediction:
            return None

        def load(name: str) -> np.ndarray | None:
            sha = row.prediction.get(name)
            return None if sha is None else np.asarray(self.storage.load_array(sha))

        pseudo = load("pseudo_label")
        assert pseudo is not None
        return Prediction(
            pseudo.astype(np.uint8), load("mutual_info"), load("entropy"), load("confidence")
        )

    def _refined(self, row: _ScanRow) -> Refined | None:
        if row.refined is None:
            return None
        summary = {
            "label_version": row.refined.version,
            "histogram_before": {}
            if row.refined_parent is None
            else self._histogram(row.refined_parent.class_counts),
            "histogram_after": self._histogram(row.refined.class_counts),
            "unit": "pixels",
        }
        return Refined(load_mask(self.storage, row.refined), summary)

    def _histogram(self, counts: dict[str, Any]) -> dict[str, int]:
        names = self._schema.names
        out: dict[str, int] = {}
        for key, n in counts.items():
            cls = int(key)
            name = names[cls] if cls < len(names) else "unlabelled" if cls == UNLABELLED else key
            out[name] = out.get(name, 0) + int(n)
        return out

    def points(self, record: ScanRecord) -> Points | None:
        """The stored scan file's points (checked against pixel.npy); None when unreadable."""
        if not self.read_points:
            return None
        row = next(r for r in self._rows if r.name == record.name)
        link = link_source(
            self.storage, row.source_sha256, self._work / f"source{row.id}", row.source_name
        )
        try:
            scan = read_source_scan(
                link, fmt=row.source_format, index=row.source_index, schema=self._schema
            )
        except SphereLabelError:
            return None
        pixel = record.projected.pixel
        if len(scan) != len(pixel):
            return None
        labels = scan.labels
        mask = record.projected.labels
        if labels is None and mask is not None:
            inside = pixel[:, 0] >= 0
            labels = np.full(len(pixel), UNLABELLED, dtype=np.uint8)
            labels[inside] = mask[pixel[inside, 0], pixel[inside, 1]]
        return Points(scan.scanner_xyz(), labels)

    def events(self) -> list[EffortEvent]:
        return list(self._events)


def _pairs(session: Session, query: sa.Select[Any, Any]) -> dict[Any, Any]:
    """A two-column query as a dict (a Result has ``keys()``: ``dict(result)`` would misread it)."""
    return {key: value for key, value in session.execute(query)}


def _safe_url(settings: Settings) -> str:
    url = sa.engine.make_url(settings.sqlalchemy_url)
    return url.render_as_string(hide_password=True)


@contextmanager
def open_project_source(
    name: str, data_dir: Path | None, read_points: bool = True
) -> Iterator[ProjectSource]:
    """The project ``name`` of the configured server (``data_dir`` overrides its data dir)."""
    settings = get_settings() if data_dir is None else Settings(data_dir=data_dir)
    if data_dir is not None and not data_dir.is_dir():
        raise ConfigError("data dir not found", path=data_dir)
    with tempfile.TemporaryDirectory(prefix="spherelabel-report-") as work:
        yield ProjectSource(settings, name, read_points=read_points, work=Path(work))
