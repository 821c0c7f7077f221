"""The ingest task: uploaded file -> projection -> features -> feature cube -> stored artefacts.

``run_ingest`` is the pure processing function of an ``ingest`` (or ``features``) job row; the queue
wiring calls it with the worker's session factory and storage. It moves the job queued -> running
-> succeeded | failed | cancelled, reports progress (which is also the heartbeat) and leaves the
scan ``ready`` with its artefacts, or ``failed`` with the reason. Ground-truth labels that came
with the file become label version 1 (source ``import``) of a scan that has no labels yet, unless
the upload said ``import_labels=false`` (they then stay the ground-truth layer only).
Idempotent: running it again replaces the scan's artefact rows (blobs are content-addressed).
"""

from __future__ import annotations

import os
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import sqlalchemy as sa
from sqlalchemy.orm import Session, sessionmaker

from server.db import Artefact, Job, JobStatus, JobType, LabelSource, Scan, ScanStatus
from server.db.session import begin_write
from server.services import artefacts as artefacts_service
from server.services import jobs as jobs_service
from server.services import labels as labels_service
from server.storage import Storage
from spherelabel.errors import LabelError, ScanReadError, SphereLabelError
from spherelabel.progress import ProgressFn, scaled
from spherelabel.schemas import ClassSchema

_REPORT_EVERY_S = 0.5


class _Cancelled(Exception):
    pass


@dataclass
class _Reporter:
    """A ProgressFn writing throttled progress to the job row; raises _Cancelled on request."""

    session_factory: sessionmaker[Session]
    job_id: int
    last: float = field(default=0.0)

    def __call__(self, fraction: float, message: str) -> None:
        now = time.monotonic()
        if now - self.last < _REPORT_EVERY_S and fraction < 1.0:
            return
        self.last = now
        with self.session_factory() as session:
            cancel = jobs_service.report_progress(
                session, job_id=self.job_id, fraction=fraction, message=message
            )
        if cancel:
            raise _Cancelled


@dataclass
class _Inputs:
    scan_id: int
    source_sha256: str
    source_name: str
    source_format: str
    source_index: int
    schema: dict[str, Any]
    grid: dict[str, Any]
    features: dict[str, Any]
    maps: dict[str, Any]
    import_labels: bool  # labels of the file -> label version 1 (else ground-truth layer only)


@dataclass
class _Outputs:
    artefacts: list[Artefact]
    shape: tuple[int, int]
    stats: dict[str, Any]
    ground_truth: np.ndarray | None


def run_ingest(*, session_factory: sessionmaker[Session], storage: Storage, job_id: int) -> bool:
    """Process ingest/features job ``job_id``; False if it was not queued (taken, cancelled, done).

    Bad input (a file that does not read, labels that do not fit) fails the job with its message;
    any other exception fails it with the traceback and is re-raised.
    """
    with session_factory() as session:
        if not jobs_service.start_job(session, job_id=job_id):
            return False
        job = jobs_service.get_job(session, job_id=job_id)
        inputs = _claim_scan(session, job)
    if inputs is None:
        with session_factory() as session:
            jobs_service.finish_job(
                session, job_id=job_id, status=JobStatus.failed, error="the scan was deleted"
            )
        return True
    report = _Reporter(session_factory, job_id)
    try:
        out = _process(storage, inputs, report)
        report(0.97, "saving")
        version = _commit(session_factory, storage, inputs, out)
    except _Cancelled:
        _finish(session_factory, job_id, inputs.scan_id, JobStatus.cancelled, "ingest cancelled")
    except SphereLabelError as exc:
        _finish(session_factory, job_id, inputs.scan_id, JobStatus.failed, str(exc))
    except Exception:
        _finish(session_factory, job_id, inputs.scan_id, JobStatus.failed, traceback.format_exc())
        raise
    else:
        with session_factory() as session:
            jobs_service.finish_job(
                session,
                job_id=job_id,
                status=JobStatus.succeeded,
                message="ready",
                result={
                    "artefacts": len(out.artefacts),
                    "shape": list(out.shape),
                    "label_version": version,
                    "valid_pixels": out.stats["valid_pixels"],
                },
            )
    return True


def _claim_scan(session: Session, job: Job) -> _Inputs | None:
    scan = session.get(Scan, job.payload.get("scan_id"))
    if scan is None:
        return None
    features = dict(scan.project.features)
    if job.type is JobType.features:
        features.update(job.payload.get("features", {}))
    inputs = _Inputs(
        scan_id=scan.id,
        source_sha256=scan.source_sha256,
        source_name=scan.source_name,
        source_format=scan.source_format,
        source_index=scan.source_index,
        schema=scan.project.class_schema,
        grid=scan.project.grid,
        features=features,
        maps=scan.project.maps,
        import_labels=bool(job.payload.get("import_labels", True)),
    )
    begin_write(session)
    session.execute(
        sa.update(Scan).where(Scan.id == scan.id).values(status=ScanStatus.processing, error=None)
    )
    session.commit()
    return inputs


def _read(path: Path, inputs: _Inputs, schema: ClassSchema, notes: list[str]) -> Any:
    from spherelabel.io import read_scans

    try:
        scans = read_scans(path, fmt=inputs.source_format, schema=schema)
    except LabelError as exc:  # keep the geometry; say why the labels were left out
        notes.append(f"labels not imported: {exc.problem}")
        scans = read_scans(path, fmt=inputs.source_format, schema=None)
        for s in scans:
            s.labels = None
    if inputs.source_index >= len(scans):
        raise ScanReadError(f"the file holds {len(scans)} scans, not {inputs.source_index + 1}")
    scan = scans[inputs.source_index]
    if scan.labels is not None:
        try:
            schema.check_labels(scan.labels)
        except LabelError as exc:
            notes.append(f"labels not imported: {exc.problem}")
            scan.labels = None
    return scan


def _process(storage: Storage, inputs: _Inputs, progress: ProgressFn) -> _Outputs:
    from spherelabel.features import FeatureParams, compute_features
    from spherelabel.maps import MapParams, build_cube, label_mask
    from spherelabel.projected import save_projected
    from spherelabel.projection import GridParams, project

    schema = ClassSchema.model_validate(inputs.schema)
    notes: list[str] = []
    with storage.temp_dir() as tmp:
        work = Path(tmp)
        source = work / inputs.source_name
        os.symlink(storage.path(inputs.source_sha256), source)  # readers look at the suffix
        progress(0.02, "reading")
        scan = _read(source, inputs, schema, notes)
        xyz = scan.scanner_xyz()
        progress(0.1, "projecting")
        grid = GridParams.model_validate(inputs.grid)
        projection = project(xyz, grid)
        fparams = FeatureParams.model_validate(inputs.features)
        features = compute_features(xyz, fparams, progress=scaled(progress, 0.15, 0.7))
        cube = build_cube(
            scan,
            projection,
            features,
            stacks=inputs.maps["stacks"],
            params=MapParams.model_validate(inputs.maps["params"]),
            feature_params=fparams,
            source_sha256=inputs.source_sha256,
            progress=scaled(progress, 0.7, 0.9),
        )
        gt = None if scan.labels is None else label_mask(projection, scan.labels)
        folder = save_projected(
            work / "projected",
            cube,
            projection,
            labels=gt,
            palette=schema.palette(),
            point_features=features,
        )
        progress(0.92, "storing artefacts")
        artefacts = [
            artefacts_service.store_file(
                storage, path, scan_id=inputs.scan_id, name=path.relative_to(folder).as_posix()
            )
            for path in sorted(folder.rglob("*"))
            if path.is_file()
        ]
    h, w = grid.shape
    stats = {
        "points": len(scan),
        "points_on_grid": int(np.count_nonzero(projection.inside)),
        "valid_pixels": int(np.count_nonzero(cube.valid)),
        "channels": cube.channels,
        "stacks": list(cube.manifest["stacks"]),
        "notes": notes + list(cube.manifest.get("notes", [])),
        "has_ground_truth": gt is not None,
    }
    return _Outputs(artefacts=artefacts, shape=(h, w), stats=stats, ground_truth=gt)


def _commit(
    session_factory: sessionmaker[Session], storage: Storage, inputs: _Inputs, out: _Outputs
) -> int | None:
    """Swap the scan's artefact rows, mark it ready, import the ground truth as version 1."""
    with session_factory() as session:
        begin_write(session)
        scan = session.get(Scan, inputs.scan_id)
        if scan is None:
            raise ScanReadError("the scan was deleted while it was processed")
        session.execute(
            sa.delete(Artefact).where(Artefact.scan_id == scan.id, Artefact.prediction_id.is_(None))
        )
        session.add_all(out.artefacts)
        scan.status = ScanStatus.ready
        scan.height, scan.width = out.shape
        scan.stats = {**scan.stats, "ingest": out.stats}
        session.commit()
        if out.ground_truth is None or not inputs.import_labels or scan.head_version != 0:
            return None
        row = labels_service.save_version(
            session,
            storage,
            scan=scan,
            base_version=0,
            mask=out.ground_truth,
            verified=None,
            author_id=None,
            source=LabelSource.imported,
            message="labels of the source file",
        )
        return row.version


def _finish(
    session_factory: sessionmaker[Session], job_id: int, scan_id: int, status: JobStatus, why: str
) -> None:
    with session_factory() as session:
        jobs_service.finish_job(
            session, job_id=job_id, status=status, message=why.splitlines()[-1][:500], error=why
        )
        begin_write(session)
        session.execute(
            sa.update(Scan)
            .where(Scan.id == scan_id)
            .values(status=ScanStatus.failed, error=why[:4000])
        )
        session.commit()
