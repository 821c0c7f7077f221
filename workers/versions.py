"""The join of a training: score, register the model version once, promote it or not, refresh.

1. The new ensemble and the active one are scored on the plan's validation scans (human labels
   only) with ``workers.ensemble``: the new one from the validation probabilities its members
   stored at their best epoch (``score_probs``), the active one by running it (``score``).
2. The version is registered under the parent job's id (the idempotency key, a unique index):
   a second join of the same job finds it and goes on from the stored decision instead of
   creating another (``models_service.register_model_version(job_id=...)``).
3. Promotion (``options.promote``): ``if_not_worse`` makes it active when its validation mIoU
   (without Void) is at least the active version's minus ``tolerance``, or when there is no active
   version; else it stays a candidate. Without validation scans there is nothing to compare, so it
   is promoted only if no version is active.
4. After a promotion (``options.refresh``) predict jobs refresh the predictions and review
   queue of every ready scan not fully labelled by people: ``models_service.refresh_jobs``, the
   jobs a promotion through the API queues too, created once per train job.
"""

from __future__ import annotations

from typing import Any

import sqlalchemy as sa
from sqlalchemy.orm import Session

from contracts.errors import Contended
from contracts.jobs import TrainOptions
from server.db import Job, ModelStatus, ModelVersion, Project, Scan
from server.services import models as models_service

from .ensemble import active_version, load_members, score, score_probs
from .jobrun import JobFailed, JobRun, Outcome
from .member_jobs import child_ids, lock_job, stored_plan
from .samples import labelled_sample


def join(run: JobRun, job: Job) -> Outcome:
    """The body of a train job whose members all succeeded (see the module docstring)."""
    ctx, storage = run.ctx, run.ctx.storage
    run.progress(0.95, "scoring the new version")
    with ctx.db.session_factory() as session:
        parent = session.get(Job, job.id)
        assert parent is not None
        session.refresh(parent)
        plan = stored_plan(parent)
        opts = TrainOptions.model_validate(plan.options)
        project = session.get(Project, job.project_id)
        if project is None:
            raise JobFailed("the project was deleted")
        members = [session.get(Job, i) for i in child_ids(parent)]
        if any(m is None or "weights_sha256" not in m.result for m in members):
            raise JobFailed("a member's result is missing")
        member_rows = [m.result for m in members if m is not None]
        existing = session.scalar(sa.select(ModelVersion).where(ModelVersion.job_id == job.id))
        val, val_ids = [], []
        for entry in plan.val:
            scan = session.get(Scan, entry.scan_id)
            if scan is not None:
                val.append(
                    labelled_sample(session, storage, scan, label_version=entry.label_version)
                )
                val_ids.append(scan.id)
        active = active_version(session, project.id)
    if existing is None:
        metrics = _evaluate(run, member_rows, val, val_ids, active, opts)
        with ctx.db.session_factory() as session:
            version = models_service.register_model_version(
                session,
                project_id=project.id,
                members=member_rows,
                metrics=metrics,
                recipe=plan.model_dump(
                    mode="json", include={"stack", "params", "options", "train", "val"}
                ),
                name=f"train job {job.id}",
                job_id=job.id,
            )
        run.log(f"registered model version {version.version}: {metrics['decision']}")
    else:
        version = existing
    promote = bool(version.metrics.get("promote"))
    if promote and version.status is ModelStatus.candidate:
        with ctx.db.session_factory() as session:
            _promote(session, version.id)
        run.log(f"model version {version.version} is now active")
    predict_id = None
    if promote and opts.refresh:
        predict_id = refresh_predictions(run, job.id, version.id, project.id)
    with ctx.db.session_factory() as session:
        parent = session.get(Job, job.id)
        assert parent is not None
        final = session.get(ModelVersion, version.id)
        assert final is not None
        result: dict[str, Any] = {
            **parent.result,
            "model_version_id": final.id,
            "version": final.version,
            "status": final.status.value,
            "promoted": final.status is ModelStatus.active,
            "decision": final.metrics.get("decision"),
            "val_miou": final.metrics.get("val_miou"),
            "active_val_miou": final.metrics.get("active_val_miou"),
            "predict_job_id": predict_id,
        }
    return Outcome(result=result, message=f"model version {final.version}: {result['decision']}")


def _evaluate(
    run: JobRun,
    members: list[dict[str, Any]],
    val: list[Any],
    val_ids: list[int],
    active: ModelVersion | None,
    opts: TrainOptions,
) -> dict[str, Any]:
    """Scores of the new (and active) ensemble and the promotion decision, as version metrics.

    The new ensemble is scored from the validation probabilities its members stored when they
    trained (no forward pass); only a member without them (an older worker) is run again.
    """
    from models.checkpoint import load_checkpoint
    from models.infer import resolve_device

    ctx, storage = run.ctx, run.ctx.storage
    device = resolve_device(ctx.device)

    def check(fraction: float, message: str) -> None:  # a cancel stops the scoring
        run.check()

    new = [load_checkpoint(storage.path(m["weights_sha256"]), device=device) for m in members]
    stored = _stored_probs(storage, members, val_ids) if val else None
    if stored is not None:
        new_scores: dict[str, Any] | None = score_probs(new[0].meta.class_schema, val, stored)
    else:
        new_scores = score(new, val, ctx.device, check) if val else None
    active_scores = None
    if active is not None and val:
        old = load_members(storage, active, ctx.device)
        if old[0].meta.class_schema.names == new[0].meta.class_schema.names:
            active_scores = score(old, val, ctx.device, check)
    new_miou = None if new_scores is None else new_scores.get("miou_no_void")
    old_miou = None if active_scores is None else active_scores.get("miou_no_void")
    promote, decision = _decide(opts, active, new_miou, old_miou)
    return {
        "val": new_scores,
        "val_miou": new_miou,
        "active_version": None if active is None else active.version,
        "active_val_miou": old_miou,
        "val_scans": len(val),
        "members": {m["name"]: m.get("val_miou_no_void") for m in members},
        "promote": promote,
        "decision": decision,
    }


def _stored_probs(
    storage: Any, members: list[dict[str, Any]], val_ids: list[int]
) -> list[list[Any]] | None:
    """``probs[scan][member]`` from the members' ``val_probs_sha256`` blobs, or None when a
    member has none (or lacks a scan)."""
    import numpy as np

    per_member = []
    for m in members:
        sha = m.get("val_probs_sha256")
        if not sha or not storage.exists(sha):
            return None
        with np.load(storage.path(sha)) as npz:
            if any(str(i) not in npz for i in val_ids):
                return None
            per_member.append([npz[str(i)] for i in val_ids])
    return [list(scan) for scan in zip(*per_member, strict=True)]


def _decide(
    opts: TrainOptions, active: ModelVersion | None, new: float | None, old: float | None
) -> tuple[bool, str]:
    if opts.promote == "always":
        return True, "promoted (promote=always)"
    if opts.promote == "never":
        return False, "kept as candidate (promote=never)"
    if active is None:
        return True, "promoted: no version was active"
    if new is None or old is None:
        return False, "kept as candidate: no validation score to compare with the active version"
    if new >= old - opts.tolerance:
        return True, f"promoted: val mIoU {new:.4f} vs {old:.4f} of version {active.version}"
    return False, f"kept as candidate: val mIoU {new:.4f} < {old:.4f} of version {active.version}"


def _promote(session: Session, model_id: int) -> None:
    for _ in range(3):
        try:
            models_service.promote(session, model_id=model_id)
            return
        except Contended:  # a concurrent promotion; ours retires it on the next try
            session.rollback()
    raise JobFailed(f"could not promote model version {model_id}")


def refresh_predictions(run: JobRun, parent_id: int, model_id: int, project_id: int) -> int | None:
    """Queue the refresh's predict jobs (``models_service.refresh_jobs``) once per train job;
    the first job's id is returned (``result["predict_job_id"]``; all in ``predict_job_ids``)."""
    with run.ctx.db.session_factory() as session:
        parent = lock_job(session, parent_id)
        assert parent is not None
        if "predict_job_id" in parent.result:
            session.commit()
            found: int | None = parent.result["predict_job_id"]
            return found
        jobs = models_service.refresh_jobs(
            session, project_id=project_id, model_id=model_id, created_by_id=parent.created_by_id
        )
        ids = [j.id for j in jobs]
        scans = sum(len(j.payload["scan_ids"]) for j in jobs)
        parent.result = {
            **parent.result,
            "predict_job_id": ids[0] if ids else None,
            "predict_job_ids": ids,
        }
        session.commit()
    if not ids:
        run.log("every scan is fully labelled: no predictions to refresh")
        return None
    for job_id in ids:
        run.ctx.enqueue(job_id)
    run.log(f"queued predict job(s) {ids} for {scans} scan(s)")
    return ids[0]
