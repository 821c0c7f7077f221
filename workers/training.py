"""Train jobs: a plan, one child job per ensemble member, then the join (``workers.versions``).

A train job (the parent) plans once — the training and validation scans with the label version
of each pinned, the members with their seeds and warm-start weights (member i of the base
version — ``base_model_version_id``, else the active one — when it is the same network on the
same stack and fusion; else from scratch), the training parameters —
stores the plan in its ``result`` and creates one child train job per member in the same
transaction, then puts the children on the queue and stays running. Children are ordinary jobs
(claimed, heartbeated, retried or failed by the reaper, cancelled), so members train in parallel on
whichever workers take them; each child's heartbeat also keeps its parent alive. A member trains
in a scratch folder of the data volume and stores its best checkpoint as a blob only when done:
a worker killed mid-training leaves nothing any row refers to. With the checkpoint it stores the
best epoch's probabilities on the validation scans (``val_probs_sha256``, float16 per scan id),
so the join scores the new ensemble without running its members again.

When a child finishes, ``settle`` looks at its siblings under a lock on the parent row: a failed
member cancels the others and fails the parent, a cancelled one cancels it, and the last
successful member runs the join in its own process. Run again (duplicate delivery, the reaper),
the parent reuses its plan and children, so a training creates one model version, never two.

Validation scans are chosen by a stable hash of the scan ids (``val_fraction`` of the labelled
scans, at least one when there are two), so successive versions are compared on the same scans.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from pydantic import ValidationError
from sqlalchemy.orm import Session

from contracts.jobs import (
    DEFAULT_STACK,
    MemberPayload,
    TrainOptions,
    TrainPayload,
)
from contracts.members import DEFAULT_MEMBERS
from contracts.queue import queued_job_ids
from contracts.train import MemberPlan, ScanRef, TrainParams, TrainPlan
from models.dataset import ScanSample
from server.db import Job, JobStatus, JobType, ModelVersion, Project, Scan, utcnow
from server.services import jobs as jobs_service
from server.services import projects as projects_service
from server.services.human_labels import human_version
from spherelabel.stacks import resolve

from .context import WorkerContext
from .ensemble import active_version
from .jobrun import JobCancelled, JobFailed, JobRun, Outcome, execute
from .member_jobs import child_ids, lock_job, stored_plan
from .samples import labelled_sample, project_scans
from .versions import join

if TYPE_CHECKING:
    from models.train import TrainParams as MemberTrainParams


def member_params(params: TrainParams, *, seed: int, device: str) -> MemberTrainParams:
    """One member's ``models.train.TrainParams`` from a plan's parameters (the member job and the
    loop benchmark's direct baseline train with exactly these)."""
    from models.tiling import TileParams
    from models.train import TrainParams as MemberTrainParams

    return MemberTrainParams(
        epochs=params.epochs,
        patience=params.patience,
        lr=params.lr,
        batch_size=params.batch_size,
        tiles=TileParams(n_tiles=params.tiles.n_tiles, buffer=params.tiles.buffer),
        fusion=params.fusion,
        pseudo_threshold=params.pseudo_threshold,
        pseudo_weight=params.pseudo_weight,
        time_budget_s=params.time_budget_s,
        seed=seed,
        device=device,
    )


# -- the parent ---------------------------------------------------------------------------------
def run_parent(ctx: WorkerContext, job: Job) -> None:
    run = JobRun(ctx, job.id)
    if run.claim():
        execute(run, parent_body)


def parent_body(run: JobRun, job: Job) -> Outcome:
    with run.ctx.db.session_factory() as session:
        if "plan" not in job.result:
            _plan(run, session, job)
        parent = session.get(Job, job.id)
        assert parent is not None
        session.refresh(parent)
        children = [session.get(Job, i) for i in child_ids(parent)]
    states = {c.status for c in children if c is not None}
    if len(states) == 1 and JobStatus.succeeded in states and None not in children:
        return join(run, parent)
    if JobStatus.failed in states or None in children:
        raise JobFailed(_failure(children))
    if JobStatus.cancelled in states:
        raise JobCancelled(f"a member of job {job.id} was cancelled")
    pending = queued_job_ids(run.ctx.huey)
    for c in children:
        if c is not None and c.status is JobStatus.queued and c.id not in pending:
            run.ctx.enqueue(c.id)
    return Outcome(
        result=parent.result, message=f"training {len(children)} member(s)", detached=True
    )


def _failure(children: list[Job | None]) -> str:
    for c in children:
        if c is None:
            return "a member job was deleted"
        if c.status is JobStatus.failed:
            return f"member {c.payload.get('member')} failed: {c.message}"
    return "a member failed"


def _options(job: Job) -> tuple[TrainPayload, TrainOptions]:
    try:
        payload = TrainPayload.model_validate(job.payload)
        return payload, TrainOptions.model_validate(payload.options)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"])
        raise JobFailed(f"train options: {where}: {first['msg']}") from None


def _val_split(project_id: int, scans: list[Scan], fraction: float) -> set[int]:
    """Ids of the validation scans: a stable, hash-ordered share of ``scans``."""
    n = len(scans)
    if n < 2 or fraction <= 0:
        return set()
    n_val = min(max(round(n * fraction), 1), n - 1)

    def key(s: Scan) -> str:
        return hashlib.sha256(f"{project_id}:{s.id}".encode()).hexdigest()

    return {s.id for s in sorted(scans, key=key)[:n_val]}


def _base_version(
    session: Session, payload: TrainPayload, opts: TrainOptions
) -> ModelVersion | None:
    if payload.base_model_version_id is not None:
        base = session.get(ModelVersion, payload.base_model_version_id)
        if base is None or base.project_id != payload.project_id:
            raise JobFailed(f"model version {payload.base_model_version_id} is not of this project")
        return base
    return active_version(session, payload.project_id) if opts.warm_start else None


def _plan(run: JobRun, session: Session, job: Job) -> None:
    """Write the plan and create the member jobs (one transaction, then queue them)."""
    from models.registry import get_member_spec

    payload, opts = _options(job)
    if session.get(Project, payload.project_id) is None:
        raise JobFailed(f"project {payload.project_id} was deleted")
    scans, missing = project_scans(session, payload.project_id, payload.scan_ids or None)
    labelled = [(s, v) for s in scans if (v := human_version(session, s.id)) is not None]
    if not labelled:
        raise JobFailed("no scan of the project has labels to train on")
    if missing:
        run.log(f"scans left out (deleted or not ready): {missing}")
    base = _base_version(session, payload, opts)
    names: list[str] = (
        list(opts.member_names or [])
        or (
            [str(m["name"]) for m in base.members] if base is not None and opts.warm_start else None
        )
        or [DEFAULT_MEMBERS[i % len(DEFAULT_MEMBERS)] for i in range(payload.members)]
    )
    for name in names:
        get_member_spec(name)
    base_stack = str(base.members[0].get("stack")) if base is not None and base.members else None
    stack = resolve(opts.stack or base_stack or DEFAULT_STACK).name  # canonical, as stored
    val_ids = _val_split(payload.project_id, [s for s, _ in labelled], opts.val_fraction)
    fusion = opts.fusion if len(resolve(stack).channels) > 3 else "early"  # as train_member
    members = []
    for i, name in enumerate(names):
        init = None
        if base is not None and opts.warm_start and i < len(base.members):
            m = base.members[i]  # the same network on the same inputs, or start from scratch
            if m.get("name") == name and m.get("stack") == stack and m.get("fusion") == fusion:
                init = m.get("weights_sha256")
        members.append(MemberPlan(name=name, seed=opts.seed + i, init_sha256=init))
    plan = TrainPlan(
        stack=stack,
        members=members,
        train=[
            ScanRef(scan_id=s.id, label_version=v.version)
            for s, v in labelled
            if s.id not in val_ids
        ],
        val=[
            ScanRef(scan_id=s.id, label_version=v.version) for s, v in labelled if s.id in val_ids
        ],
        base_model_version_id=None if base is None else base.id,
        pseudo_model_version_id=None if base is None or not opts.pseudo_labels else base.id,
        params=TrainParams.from_job(payload, opts),
        options=opts.model_dump(),
    )
    parent = lock_job(session, job.id)
    if parent is None or parent.status is not JobStatus.running:
        session.rollback()
        raise JobFailed(f"job {job.id} is no longer running")
    if "plan" in parent.result:  # planned by a concurrent run meanwhile
        session.commit()
        return
    children = [
        jobs_service.new_job(
            type=JobType.train,
            payload=MemberPayload(
                project_id=payload.project_id,
                parent_job_id=job.id,
                member_index=i,
                member=m.name,
            ),
            user=None,
            project_id=payload.project_id,
        )
        for i, m in enumerate(members)
    ]
    for c in children:
        c.created_by_id = parent.created_by_id
    session.add_all(children)
    session.flush()
    parent.result = {
        **parent.result,
        "plan": plan.model_dump(mode="json"),
        "members": [
            {"name": m.name, "job_id": c.id} for m, c in zip(members, children, strict=True)
        ],
    }
    parent.message = f"training {len(members)} member(s) on {len(plan.train)} scan(s)"
    session.commit()
    run.log(
        f"plan: {len(members)} member(s) {', '.join(names)} on stack {stack}; "
        f"{len(plan.train)} training, {len(plan.val)} validation scan(s)"
        + (f"; warm start from version {base.version}" if base is not None else "")
    )


# -- one member ---------------------------------------------------------------------------------
def run_member(ctx: WorkerContext, job: Job) -> None:
    parent_id = int(job.payload["parent_job_id"])
    with ctx.db.session_factory() as session:
        parent = session.get(Job, parent_id)
        siblings = child_ids(parent) if parent is not None else [job.id]
    run = JobRun(ctx, job.id, parent_id=parent_id, siblings=siblings)
    if run.claim():
        execute(run, member_body)
        settle(ctx, parent_id, may_join=True)


def member_body(run: JobRun, job: Job) -> Outcome:
    from models.registry import get_member_spec
    from models.train import EpochReport, train_member

    ctx, payload = run.ctx, MemberPayload.model_validate(job.payload)
    storage = ctx.storage
    with ctx.db.session_factory() as session:
        parent = session.get(Job, payload.parent_job_id)
        if parent is None or "plan" not in parent.result:
            raise JobFailed(f"the train job {payload.parent_job_id} of this member is gone")
        plan = stored_plan(parent)
        project = session.get(Project, payload.project_id)
        if project is None:
            raise JobFailed(f"project {payload.project_id} was deleted")
        schema = projects_service.class_schema(project)
        train: list[ScanSample] = []
        val: list[ScanSample] = []
        val_ids: list[int] = []
        gone: list[int] = []
        for refs, samples in ((plan.train, train), (plan.val, val)):
            for entry in refs:
                scan = session.get(Scan, entry.scan_id)
                if scan is None:
                    gone.append(entry.scan_id)
                    continue
                if samples is val:
                    val_ids.append(scan.id)
                pseudo = plan.pseudo_model_version_id if samples is train else None
                samples.append(
                    labelled_sample(
                        session,
                        storage,
                        scan,
                        label_version=entry.label_version,
                        pseudo_model_id=pseudo,
                    )
                )
    if gone:
        run.log(f"scans deleted since the plan, left out: {gone}")
    if not train:
        raise JobFailed("every training scan of the plan was deleted")
    spec = plan.members[payload.member_index]
    train_params = member_params(plan.params, seed=spec.seed, device=ctx.device)
    init = spec.init_sha256
    init_path = storage.path(init) if init and storage.exists(init) else None

    def on_epoch(r: EpochReport) -> None:
        val_text = "" if r.val is None else f", val mIoU {r.score:.4f}"
        run.log(
            f"{spec.name} epoch {r.epoch}: loss {r.train_loss:.4f}{val_text}"
            f" ({r.seconds:.1f} s){' *' if r.best else ''}"
        )

    run.log(
        f"training {spec.name} (seed {spec.seed}) on {len(train)} scan(s)"
        + (", warm start" if init_path else "")
    )
    with storage.temp_dir() as tmp:
        out = Path(tmp) / f"{spec.name}.pt"
        result = train_member(
            spec.name,
            train,
            val,
            schema=schema,
            stack=plan.stack,
            params=train_params,
            init_from=init_path,
            out=out,
            on_epoch=on_epoch,
            progress=run.progress,
        )
        run.check()
        blob = storage.put_file(out)
        val_blob = None
        if result.val_probs:
            probs = Path(tmp) / "val_probs.npz"
            arrays: dict[str, Any] = dict(zip(map(str, val_ids), result.val_probs, strict=True))
            with probs.open("wb") as fh:
                np.savez(fh, **arrays)
            val_blob = storage.put_file(probs).sha256
    member_spec = get_member_spec(spec.name)
    val_scores = result.meta.metrics.get("val") or {}
    return Outcome(
        message=f"{spec.name}: best epoch {result.best_epoch}",
        result={
            "name": spec.name,
            "arch": member_spec.arch,
            "encoder": member_spec.encoder,
            "stack": result.meta.inputs.stack,
            "fusion": result.meta.member.fusion,
            "in_channels": result.meta.member.in_channels,
            "seed": spec.seed,
            "weights_sha256": blob.sha256,
            "warm_start": init_path is not None,
            "best_epoch": result.best_epoch,
            "epochs_run": result.meta.metrics.get("epochs_run"),
            "val_miou_no_void": val_scores.get("miou_no_void"),
            "val_probs_sha256": val_blob,
            "train_loss": result.meta.metrics.get("train_loss"),
        },
    )


# -- settling the parent ------------------------------------------------------------------------
def settle(ctx: WorkerContext, parent_id: int, *, may_join: bool) -> None:
    """After a member ended: finish, cancel or join the parent (see the module docstring).

    ``may_join`` False (the reaper, which runs no torch) re-queues the parent for the join.
    """
    with ctx.db.session_factory() as session:
        parent = lock_job(session, parent_id)
        if parent is None or parent.status is not JobStatus.running or "join" in parent.result:
            session.commit()
            return
        children = [session.get(Job, i) for i in child_ids(parent)]
        unfinished = [c for c in children if c is not None and not c.status.finished]
        failed = None in children or any(c.status is JobStatus.failed for c in children if c)
        cancelled = any(c.status is JobStatus.cancelled for c in children if c)
        now = utcnow()
        if failed:  # no point in training the others
            for c in unfinished:
                c.cancel_requested = True
                if c.status is JobStatus.queued:
                    c.status, c.finished_at = JobStatus.cancelled, now
                    c.message = "cancelled: another member failed"
            unfinished = [c for c in unfinished if not c.status.finished]
        if unfinished:
            session.commit()
            return
        if failed or cancelled:
            status = JobStatus.failed if failed else JobStatus.cancelled
            why = _failure(children) if failed else "a member was cancelled"
            parent.status, parent.finished_at, parent.message = status, now, why[:500]
            parent.error = why if failed else None
            session.commit()
            return
        if not may_join:
            parent.status, parent.worker = JobStatus.queued, None
            parent.message = "members trained; waiting for a worker to register the version"
            session.commit()
            ctx.enqueue(parent_id)
            return
        parent.result = {**parent.result, "join": {"worker": ctx.name, "at": now.isoformat()}}
        parent.worker, parent.heartbeat_at = ctx.name, now
        session.commit()
    run = JobRun(ctx, parent_id)
    if run.adopt():
        execute(run, join)
