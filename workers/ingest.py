"""The ingest task: uploaded file -> full read -> scanner pose -> projection -> features -> feature
cube -> stored artefacts (-> a predict job when the project has an active model).

``ingest_body`` is the body of an ``ingest`` (or ``features``) job, run by the common job runtime
(``workers.jobrun``: claim, heartbeat, progress, cancel, final status). It leaves the scan
``ready`` with its artefacts, or ``failed`` with the reason (bad input, a cancel, a crash); a
cancel stops it at the next progress report until it starts saving. Ground-truth labels that came
with the file become label version 1 (source ``import``) of a scan that has no labels yet, unless
the upload said ``import_labels=false`` (they then stay the ground-truth layer only).
Idempotent: running it again replaces the scan's artefact rows (blobs are content-addressed).

The scanner pose comes from the file, from the position a user gave (``Scan.stats``
``given_position``), or is estimated from the points (``spherelabel.scanner_pose``); a cloud that is
not a single-position scan fails with the hint to give the position (PATCH scanner_position), as
does a projection whose points pile up on a handful of pixels: never a one-pixel ``ready``. A
scan that becomes ready in a project with an active model gets a predict job (pseudo-labels,
uncertainty, review items) in the same transaction, queued once the ingest has succeeded, so new
scans arrive pre-labelled. Error messages name the file as uploaded, never a server path.
"""

from __future__ import annotations

import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import sqlalchemy as sa
from sqlalchemy.orm import Session

from server.db import (
    Artefact,
    Job,
    JobType,
    LabelSource,
    ModelStatus,
    ModelVersion,
    Scan,
    ScanStatus,
)
from server.db.session import begin_write
from server.schemas.jobs import PredictPayload
from server.services import artefacts as artefacts_service
from server.services import jobs as jobs_service
from server.services import labels as labels_service
from server.services.scans import GIVEN_POSITION, SCANNER_POSITION_HINT, public_error
from server.source_files import link_source, read_source_scan
from server.storage import Storage
from spherelabel.errors import LabelError, ScanReadError, SphereLabelError
from spherelabel.progress import ProgressFn, scaled
from spherelabel.schemas import ClassSchema

from .context import WorkerContext
from .jobrun import JobCancelled, JobFailed, JobLost, JobRun, Outcome, execute

MIN_VALID_PIXELS = 16
"""Fewer pixels with a point (of a scan with more points) is no scan seen from its pose."""
MAX_POINTS_PER_PIXEL = 10_000
"""More points per valid pixel than this: they pile up, the pose is wrong (a dense 0.25° scan
holds a few per pixel; 10,000 leaves room for huge scans on coarse grids)."""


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
    given_position: list[float] | None  # a user's scanner position, file coordinates


@dataclass
class _Outputs:
    artefacts: list[Artefact]
    shape: tuple[int, int]
    stats: dict[str, Any]
    ground_truth: np.ndarray | None
    pose: dict[str, Any]  # position (world), provenance, score, estimate, matrix
    source: dict[str, Any]  # what the full read found (the upload's check saw headers only)


def run_ingest(ctx: WorkerContext, job: Job) -> None:
    """The task of ingest and features jobs: claim the row, run ``ingest_body``."""
    run = JobRun(ctx, job.id)
    if run.claim():
        execute(run, ingest_body)


def ingest_body(run: JobRun, job: Job) -> Outcome:
    """Ingest the job's scan (module docstring); the scan is marked failed, with the reason, when
    the job fails or is cancelled (the runtime records the job's end)."""
    with run.ctx.db.session_factory() as session:
        inputs = _claim_scan(session, job)
    if inputs is None:
        raise JobFailed(jobs_service.SCAN_DELETED)
    try:
        out = _process(run.ctx.storage, inputs, run.progress)
        run.progress(0.97, "saving")
        run.storing()
        version, predict_id = _commit(run.ctx, inputs, out)
    except JobLost:  # another worker runs it now: the scan is its business
        raise
    except JobCancelled:
        _fail_scan(run.ctx, inputs.scan_id, "ingest cancelled")
        raise
    except SphereLabelError as exc:
        _fail_scan(run.ctx, inputs.scan_id, str(exc))
        raise
    except Exception:
        _fail_scan(run.ctx, inputs.scan_id, traceback.format_exc())
        raise
    return Outcome(
        message="ready",
        result={
            "artefacts": len(out.artefacts),
            "shape": list(out.shape),
            "label_version": version,
            "valid_pixels": out.stats["valid_pixels"],
            "predict_job_id": predict_id,
        },
        follow_up=() if predict_id is None else (predict_id,),
    )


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
        given_position=scan.stats.get(GIVEN_POSITION),
    )
    begin_write(session)
    session.execute(
        sa.update(Scan).where(Scan.id == scan.id).values(status=ScanStatus.processing, error=None)
    )
    session.commit()
    return inputs


def _read(path: Path, inputs: _Inputs, schema: ClassSchema, notes: list[str]) -> Any:
    fmt, index = inputs.source_format, inputs.source_index
    try:
        scan = read_source_scan(path, fmt=fmt, index=index, schema=schema)
    except LabelError as exc:  # keep the geometry; say why the labels were left out
        notes.append(f"labels not imported: {exc.problem}")
        scan = read_source_scan(path, fmt=fmt, index=index, schema=None)
        scan.labels = None
    if scan.labels is not None:
        try:
            schema.check_labels(scan.labels)
        except LabelError as exc:
            notes.append(f"labels not imported: {exc.problem}")
            scan.labels = None
    return scan


def _process(storage: Storage, inputs: _Inputs, progress: ProgressFn) -> _Outputs:
    with storage.temp_dir() as tmp:
        work = Path(tmp)
        try:
            return _process_in(work, storage, inputs, progress)
        except SphereLabelError as exc:  # name the file as uploaded, not the worker's copy
            raise public_error(exc, shown=inputs.source_name, hidden=work) from None


def _pose(scan: Any, inputs: _Inputs) -> tuple[Any, dict[str, Any]]:
    """The scan with its scanner pose resolved, and what the stats say of it."""
    from spherelabel.scanner_pose import ScannerPoseError, resolve_scanner_pose

    try:
        posed = resolve_scanner_pose(scan, given=inputs.given_position)
    except ScannerPoseError as exc:
        raise ScannerPoseError(exc.problem, hint=_position_hint(inputs.scan_id)) from None
    estimate = posed.pose_estimate  # the estimate's numbers (estimated poses only)
    return posed, {
        "position": posed.scanner_position.tolist(),
        "provenance": posed.pose_provenance,
        "score": None if estimate is None else estimate["score"],
        "estimate": estimate,
        "matrix": posed.pose.tolist(),
    }


def _position_hint(scan_id: int) -> str:
    return "give the scanner position: " + SCANNER_POSITION_HINT.replace("{id}", str(scan_id))


def _check_spread(projection: Any, points: int, scan_id: int) -> None:
    """Refuse a projection whose points pile up on a few pixels (a wrong scanner position)."""
    on_grid = int(np.count_nonzero(projection.inside))
    valid = int(np.count_nonzero(projection.winner >= 0))
    few = valid < MIN_VALID_PIXELS and points >= MIN_VALID_PIXELS
    if few or on_grid > MAX_POINTS_PER_PIXEL * max(valid, 1):
        raise ScanReadError(
            f"{on_grid:,} of {points:,} points fall on only {valid:,} pixel(s) of the grid: seen "
            "from this scanner position the cloud is no scan",
            hint=_position_hint(scan_id),
        )


def _process_in(work: Path, storage: Storage, inputs: _Inputs, progress: ProgressFn) -> _Outputs:
    from spherelabel.features import FeatureParams, compute_features
    from spherelabel.io.summary import field_types
    from spherelabel.maps import MapParams, build_cube, label_mask
    from spherelabel.projected import save_projected
    from spherelabel.projection import GridParams, project

    schema = ClassSchema.model_validate(inputs.schema)
    notes: list[str] = []
    source = link_source(storage, inputs.source_sha256, work, inputs.source_name)
    progress(0.02, "reading")
    scan = _read(source, inputs, schema, notes)
    progress(0.06, "scanner pose")
    scan, pose = _pose(scan, inputs)
    xyz = scan.scanner_xyz()
    progress(0.1, "projecting")
    grid = GridParams.model_validate(inputs.grid)
    projection = project(xyz, grid)
    _check_spread(projection, len(scan), inputs.scan_id)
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
        previews=False,  # the server renders each preview on its first request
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
        "off_grid": projection.off_grid_summary(),
        "valid_pixels": int(np.count_nonzero(cube.valid)),
        "channels": cube.channels,
        "stacks": list(cube.manifest["stacks"]),
        "notes": notes + list(cube.manifest.get("notes", [])),
        "has_ground_truth": gt is not None,
    }
    source_stats = {
        "name": scan.name,
        "points": len(scan),
        "points_in_file": scan.report.points_in_file,
        "dropped_non_finite": scan.report.dropped_non_finite,
        "fields": field_types(scan),
        "crs": scan.crs,
        "schema": scan.schema,
        "notes": list(scan.report.notes),
    }
    return _Outputs(
        artefacts=artefacts,
        shape=(h, w),
        stats=stats,
        ground_truth=gt,
        pose=pose,
        source=source_stats,
    )


def _commit(ctx: WorkerContext, inputs: _Inputs, out: _Outputs) -> tuple[int | None, int | None]:
    """Swap the scan's artefact rows, mark it ready (with a predict job when the project has an
    active model), import the ground truth as version 1; (label version, predict job id)."""
    with ctx.db.session_factory() as session:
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
        scan.stats = {**scan.stats, "source": out.source, "pose": out.pose, "ingest": out.stats}
        predict = _predict_job(session, scan)
        session.commit()
        predict_id = None if predict is None else predict.id
        if out.ground_truth is None or not inputs.import_labels or scan.head_version != 0:
            return None, predict_id
        row = labels_service.save_version(
            session,
            ctx.storage,
            scan=scan,
            base_version=0,
            mask=out.ground_truth,
            verified=None,
            author_id=None,
            source=LabelSource.imported,
            message="labels of the source file",
        )
        return row.version, predict_id


def _predict_job(session: Session, scan: Scan) -> Job | None:
    """A queued predict job of ``scan`` with its project's active model (added, flushed), if any."""
    active = session.scalar(
        sa.select(ModelVersion.id).where(
            ModelVersion.project_id == scan.project_id, ModelVersion.status == ModelStatus.active
        )
    )
    if active is None:
        return None
    job = jobs_service.new_job(
        type=JobType.predict,
        payload=PredictPayload(
            project_id=scan.project_id, scan_ids=[scan.id], model_version_id=active
        ),
        user=None,
        project_id=scan.project_id,
    )
    job.created_by_id = scan.created_by_id
    session.add(job)
    session.flush()
    return job


def _fail_scan(ctx: WorkerContext, scan_id: int, why: str) -> None:
    with ctx.db.session_factory() as session:
        begin_write(session)
        session.execute(
            sa.update(Scan)
            .where(Scan.id == scan_id)
            .values(status=ScanStatus.failed, error=why[:4000])
        )
        session.commit()
