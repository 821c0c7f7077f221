"""Refine and export jobs: Stage 3 on a scan's points (``spherelabel.refine.stage3``).

Both read the scan's points back from its stored source file and project them on the project's
grid, then back-project a label mask, run the kNN vote (and the Random Forest) and re-project.

refine: the refined mask becomes a new label version of source ``refined``, based on the head
version seen when the job started (if someone saved meanwhile the job fails: run it again).
Running the same job twice does not add a second version (the version's message names the job).

export: per scan the labelled cloud (PLY/LAS/LAZ), the refined and diff masks and the Stage 3
report are stored as blobs, listed in the job result (``files``: scan id, name, sha256, bytes).
A scan deleted before its turn fails the job; a scan without labels is skipped and listed.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import sqlalchemy as sa
from pydantic import ValidationError

from contracts.jobs import ExportPayload, RefinePayload
from server.db import Job, LabelSource, LabelVersion, Scan
from server.services import artefacts as artefacts_service
from server.services import labels as labels_service
from server.services import projects as projects_service
from server.services.export import export_name
from server.source_files import link_source, read_source_scan
from server.storage import Storage
from spherelabel.progress import ProgressFn, scaled

from .context import WorkerContext
from .jobrun import JobFailed, JobRun, Outcome, execute

if TYPE_CHECKING:  # numba-compiled; imported lazily at run time
    from sqlalchemy.orm import Session

    from spherelabel.features import PointFeatures


def read_points(
    storage: Storage, scan: Scan, grid: dict[str, Any], blobs: dict[str, str] | None = None
) -> tuple[Any, Any]:
    """(spherelabel Scan, Projection) of a scan row's source file on the project's grid.

    The points take the scanner pose ingest resolved (``stats["pose"]``); with the scan's
    artefacts ``blobs`` (name -> SHA-256) the projection is the stored one (winner.npy,
    pixel.npy, range.npy: the very maps the labels were painted on), else it is computed."""
    from spherelabel.projected import PIXEL, RANGE, WINNER
    from spherelabel.projection import GridParams, Projection, project

    with storage.temp_dir() as tmp:
        path = link_source(storage, scan.source_sha256, Path(tmp), scan.source_name)
        points = read_source_scan(path, fmt=scan.source_format, index=scan.source_index)
    pose = scan.stats.get("pose") or {}
    if pose.get("matrix") is not None:
        points = points.with_pose(np.asarray(pose["matrix"]), provenance=pose.get("provenance"))
    xyz, params = points.scanner_xyz(), GridParams.model_validate(grid)
    if blobs and all(name in blobs for name in (WINNER, PIXEL, RANGE)):
        pixel = storage.load_array(blobs[PIXEL])
        if len(pixel) == len(points):
            winner, winner_range = (
                storage.load_array(blobs[WINNER]),
                storage.load_array(blobs[RANGE]),
            )
            return points, Projection.from_index_maps(winner, pixel, winner_range, xyz, params)
    return points, project(xyz, params)


def stage1_features(storage: Storage, session: Session, scan_id: int) -> PointFeatures | None:
    """The scan's Stage 1 per-point features stored by ingest (PointFeatures), or None for a scan
    ingested before they were stored (Stage 3 then recomputes them)."""
    from spherelabel.projected import POINT_FEATURES, unpack_point_features

    sha = artefacts_service.scan_blobs(session, scan_id=scan_id).get(POINT_FEATURES)
    if sha is None:
        return None
    return unpack_point_features(np.asarray(storage.load_array(sha)))


def _stage3(
    points: Any,
    projection: Any,
    mask: np.ndarray,
    refine: dict[str, Any],
    void: int | None,
    progress: ProgressFn,
    stage1: PointFeatures | None = None,
) -> Any:
    """Stage 3 of one scan; ``stage1``: its stored PointFeatures (same points, same order)."""
    from spherelabel.refine import RefineParams, stage3

    try:
        params = RefineParams.model_validate({"void_id": void, **refine})
    except ValidationError as exc:
        raise JobFailed(f"refine options: {exc.errors()[0]['msg']}") from None
    return stage3(
        mask,
        projection,
        points.scanner_xyz(),
        intensity=points.intensity,
        refine_params=params,
        stage1=stage1 if stage1 is not None and len(stage1.valid) == len(points) else None,
        progress=progress,
    )


def run_refine(ctx: WorkerContext, job: Job) -> None:
    run = JobRun(ctx, job.id)
    if run.claim():
        execute(run, refine_body)


def refine_body(run: JobRun, job: Job) -> Outcome:
    ctx, storage = run.ctx, run.ctx.storage
    payload = RefinePayload.model_validate(job.payload)
    marker = f"refine job {job.id}:"  # the colon: job 12 is not a prefix of job 123
    with ctx.db.session_factory() as session:
        scan = session.get(Scan, payload.scan_id)
        if scan is None:
            raise JobFailed(f"scan {payload.scan_id} was deleted")
        done = session.scalar(
            sa.select(LabelVersion).where(
                LabelVersion.scan_id == scan.id,
                LabelVersion.source == LabelSource.refined,
                LabelVersion.message.startswith(marker),
            )
        )
        if done is not None:
            return Outcome(result={"label_version": done.version, "reused": True})
        head = scan.head_version
        source = payload.label_version or head
        if source == 0:
            raise JobFailed(f"scan {scan.id} has no labels to refine")
        mask = labels_service.load_mask(
            storage, labels_service.get_version(session, scan_id=scan.id, version=source)
        )
        schema = projects_service.class_schema(scan.project)
        grid = dict(scan.project.grid)
        stage1 = stage1_features(storage, session, scan.id)
        blobs = artefacts_service.scan_blobs(session, scan_id=scan.id)
    run.progress(0.05, "reading the points")
    points, projection = read_points(storage, scan, grid, blobs)
    options = {"rf": payload.method == "rf", **payload.options}
    result = _stage3(
        points, projection, mask, options, schema.void, scaled(run.progress, 0.1, 0.9), stage1
    )
    run.check()
    with ctx.db.session_factory() as session:
        current = session.get(Scan, payload.scan_id)
        if current is None:
            raise JobFailed(f"scan {payload.scan_id} was deleted while it was refined")
        row = labels_service.save_version(
            session,
            storage,
            scan=current,
            base_version=head,
            mask=result.refined_mask,
            verified=None,
            author_id=None,
            source=LabelSource.refined,
            message=f"{marker} {payload.method} on version {source}",
        )
    changed = result.refinement.changed()
    return Outcome(
        message=f"label version {row.version}: {int(result.diff.sum())} pixel(s) changed",
        result={
            "label_version": row.version,
            "from_version": source,
            "changed_pixels": int(result.diff.sum()),
            "changed_points": changed,
        },
    )


def run_export(ctx: WorkerContext, job: Job) -> None:
    run = JobRun(ctx, job.id)
    if run.claim():
        execute(run, export_body)


def export_body(run: JobRun, job: Job) -> Outcome:
    from spherelabel.export import stage3_report, write_cloud, write_masks

    ctx, storage = run.ctx, run.ctx.storage
    payload = ExportPayload.model_validate(job.payload)
    files: list[dict[str, Any]] = []
    skipped: list[dict[str, Any]] = []
    n = len(payload.scan_ids)
    for i, scan_id in enumerate(payload.scan_ids):
        part = scaled(run.progress, i / n, (i + 1) / n)
        with ctx.db.session_factory() as session:
            scan = session.get(Scan, scan_id)
            if scan is None:
                raise JobFailed(f"scan {scan_id} was deleted")
            version = payload.label_version or scan.head_version
            if version == 0:
                skipped.append({"scan_id": scan_id, "why": "no labels"})
                continue
            row = labels_service.get_version(session, scan_id=scan_id, version=version)
            mask = labels_service.load_mask(storage, row)
            schema = projects_service.class_schema(scan.project)
            grid, name, safe = dict(scan.project.grid), scan.name, export_name(scan)
            stage1 = stage1_features(storage, session, scan_id)
            blobs = artefacts_service.scan_blobs(session, scan_id=scan_id)
        part(0.05, f"reading {name}")
        points, projection = read_points(storage, scan, grid, blobs)
        result = _stage3(points, projection, mask, {}, schema.void, scaled(part, 0.1, 0.85), stage1)
        with storage.temp_dir() as tmp:
            out = Path(tmp)
            paths = [
                write_cloud(
                    points, result.labels, out / f"{safe}.{payload.format}", schema, payload.format
                )
            ]
            paths += write_masks(out, safe, result, schema)
            report = out / f"{safe}_stage3.json"
            report.write_text(json.dumps(stage3_report(result, schema, {"label_version": version})))
            paths.append(report)
            for p in paths:
                blob = storage.put_file(p)
                files.append(
                    {"scan_id": scan_id, "name": p.name, "sha256": blob.sha256, "bytes": blob.size}
                )
        part(1.0, f"exported {name}")
    if not files:
        raise JobFailed("no scan of the export has labels")
    return Outcome(
        message=f"{len(files)} file(s) for {n - len(skipped)} scan(s)",
        result={"files": files, "skipped": skipped, "format": payload.format},
    )
