"""Predict and evaluate jobs: the ensemble on a project's scans.

predict: for every chosen scan (default every ready scan) the model version's pseudo-label,
confidence, entropies and mutual information are stored as a prediction (replacing that version's
earlier one); then the review queues of all the job's scans are rebuilt (``workers.review_queue``)
from one ranking over them (``spherelabel.selection``: superpixel regions scored on the project's
review map, with class boost, diversity and per-scan/per-class quotas); pixels people labelled are
never proposed. Scans deleted meanwhile are skipped and listed; a job whose scans are all gone
fails.

evaluate: the ensemble's scores against each scan's newest human labels (``ensemble.score``),
stored in the job result and in the version's ``metrics["evaluation"]``.
"""

from __future__ import annotations

from typing import Any, TypeVar

import sqlalchemy as sa
from pydantic import BaseModel, ValidationError
from sqlalchemy.orm import Session

from contracts.errors import Gone
from contracts.jobs import EvaluatePayload, PredictPayload
from server.db import Job, ModelVersion, Project, Scan
from server.db.session import begin_write
from server.services import labels as labels_service
from server.services import predictions as predictions_service
from server.services.human_labels import human_version
from spherelabel.progress import scaled
from spherelabel.review import ReviewParams
from spherelabel.scan import UNLABELLED
from spherelabel.selection import SelectionParams, queue_regions, scan_candidates

from .context import WorkerContext
from .ensemble import active_version, load_members, predict, score
from .jobrun import JobFailed, JobRun, Outcome, execute
from .review_queue import rebuild_scan_queue
from .samples import labelled_sample, load_sample, project_scans

P = TypeVar("P", bound=BaseModel)


def _payload(model: type[P], job: Job) -> P:
    try:
        return model.model_validate(job.payload)
    except ValidationError as exc:
        raise JobFailed(f"bad {job.type.value} payload: {exc.errors()[0]['msg']}") from None


def _version(session: Session, project_id: int, model_id: int | None) -> ModelVersion:
    if model_id is None:
        found = active_version(session, project_id)
        if found is None:
            raise JobFailed("the project has no active model version: train one first")
        return found
    row = session.get(ModelVersion, model_id)
    if row is None or row.project_id != project_id:
        raise JobFailed(f"model version {model_id} does not exist in project {project_id}")
    return row


def run_predict(ctx: WorkerContext, job: Job) -> None:
    run = JobRun(ctx, job.id)
    if run.claim():
        execute(run, predict_body)


def predict_body(run: JobRun, job: Job) -> Outcome:
    ctx, storage = run.ctx, run.ctx.storage
    payload = _payload(PredictPayload, job)
    with ctx.db.session_factory() as session:
        scans, missing = project_scans(session, payload.project_id, payload.scan_ids or None)
        if payload.scan_ids and not scans:
            raise JobFailed(f"scan(s) {missing[:20]} no longer exist or are not ready")
        version = _version(session, payload.project_id, payload.model_version_id)
        project = session.get(Project, payload.project_id)
        if project is None:
            raise JobFailed("the project was deleted")
        try:  # validated: the column is only a string
            review = ReviewParams.model_validate(
                {**ctx.config.review.model_dump(), "map": project.review_map}
            )
        except ValidationError:
            raise JobFailed(f"the project's review map {project.review_map!r} is unknown") from None
    if missing:
        run.log(f"skipped scans (deleted or not ready): {missing}")
    members = load_members(storage, version, ctx.device)
    run.log(
        f"predicting {len(scans)} scan(s) with model version {version.version}; review regions "
        f"from {review.map}"
    )
    summary: dict[str, Any] = {}
    items = 0
    selection = SelectionParams(map=review.map)
    predicted: list[tuple[Scan, tuple[int, int]]] = []
    cands = []
    for i, scan in enumerate(scans):
        part = scaled(run.progress, i / len(scans), (i + 1) / len(scans))
        with ctx.db.session_factory() as session:
            current = session.get(Scan, scan.id)
            if current is None:
                missing.append(scan.id)
                continue
            sample = load_sample(session, storage, current)
            human = human_version(session, scan.id)
            labelled = (
                labels_service.load_mask(storage, human) != UNLABELLED
                if human is not None
                else None
            )
        stats = predict(members, sample, ctx.device, scaled(part, 0.0, 0.8))
        maps = {
            "pseudo_label": stats.pseudo_label,
            "confidence": stats.confidence,
            "entropy": stats.entropy,
            "expected_entropy": stats.expected_entropy,
            "mutual_info": stats.mutual_info,
        }
        free = None if labelled is None else ~labelled
        cands.append(
            scan_candidates(stats, sample.cube, free=free, params=selection, scan=str(scan.id))
        )
        with ctx.db.session_factory() as session:
            try:
                pred = predictions_service.record_prediction(
                    session,
                    storage,
                    scan_id=scan.id,
                    model_version_id=version.id,
                    maps=maps,
                    stats={"members": [m.name for m in members], "job_id": job.id},
                )
            except Gone:  # deleted while we predicted
                missing.append(scan.id)
                cands.pop()
                continue
        predicted.append((scan, sample.shape))
        summary[str(scan.id)] = {"prediction_id": pred.id, "mean_mi": pred.mean_uncertainty}
        part(1.0, f"scan {scan.name} predicted")
    queue = queue_regions(cands, params=selection)
    for scan, shape in predicted:
        with ctx.db.session_factory() as session:
            update = rebuild_scan_queue(
                session,
                project_id=payload.project_id,
                scan_id=scan.id,
                model_version_id=version.id,
                regions=queue[str(scan.id)],
                shape=shape,
                max_overlap=ctx.config.review_overlap,
            )
        items += update.added
        summary[str(scan.id)].update(review_items=update.added, suppressed=update.suppressed)
    if not summary:
        raise JobFailed(f"every scan of the job was deleted: {missing[:20]}")
    return Outcome(
        message=f"{len(summary)} scan(s) predicted, {items} review item(s)",
        result={
            "model_version_id": version.id,
            "version": version.version,
            "scans": summary,
            "skipped": sorted(set(missing)),
            "review_items": items,
            "review_map": review.map,
        },
    )


def run_evaluate(ctx: WorkerContext, job: Job) -> None:
    run = JobRun(ctx, job.id)
    if run.claim():
        execute(run, evaluate_body)


def evaluate_body(run: JobRun, job: Job) -> Outcome:
    ctx, storage = run.ctx, run.ctx.storage
    payload = _payload(EvaluatePayload, job)
    with ctx.db.session_factory() as session:
        version = _version(session, payload.project_id, payload.model_version_id)
        scans, missing = project_scans(session, payload.project_id, payload.scan_ids or None)
        samples = []
        for s in scans:
            human = human_version(session, s.id)
            if human is not None:
                samples.append(labelled_sample(session, storage, s, label_version=human.version))
    if not samples:
        raise JobFailed("no scan with labels to evaluate on")
    members = load_members(storage, version, ctx.device)
    scores = score(members, samples, ctx.device, run.progress)
    scores.update(model_version_id=version.id, version=version.version, job_id=job.id)
    with ctx.db.session_factory() as session:
        begin_write(session)
        row = session.scalar(sa.select(ModelVersion).where(ModelVersion.id == version.id))
        if row is not None:
            row.metrics = {**row.metrics, "evaluation": scores}
        session.commit()
    miou = scores.get("miou_no_void")
    return Outcome(
        message=f"mIoU (no Void) {miou:.4f} on {len(samples)} scan(s)"
        if miou is not None
        else f"evaluated on {len(samples)} scan(s)",
        result={**scores, "skipped": missing},
    )
