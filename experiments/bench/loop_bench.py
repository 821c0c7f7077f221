"""``spherelabel bench loop``: the retrain loop end to end through the queue, against direct calls.

Setup (timed, not part of the loop): synthetic mangrove scans at the grid step are ingested into a
fresh embedded deployment (SQLite database and queue in a temporary data dir); a first model
version is trained directly on the ground truth of two scans (one epoch) and made active; every
scan then gets a "corrected" human label version: the ground truth inside four of eight azimuth
sectors, unlabelled elsewhere.

The loop (timed per phase from the job rows): a ``spherelabel worker --concurrency N`` process
(default 2 slots of one torch thread each on 2 cores, started and warmed before) takes a train
job — plan, the member jobs warm-started from the active version (two at a time on two slots),
the join (scoring against the active version on the validation scans, registration, promotion) —
and the predict jobs the promotion queues (five scans each), which refresh the predictions and
the review queue of every scan.

Baseline, same run: ``models.train.train_member`` called directly for each member, one after the
other in this process with the same torch threads, with the loop's own plan (the same scans,
label versions, seeds, warm-start weights and parameters) and the worker stopped. The ratio of
the members phase to that sum is what the queue's parallel slots gain, net of their overhead.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import numpy as np

from spherelabel.errors import ConfigError

from .report import markdown_table, write_results

SECTORS = 8


def _rounded(value: float | None) -> float | None:
    return None if value is None else round(value, 4)


def _load() -> float:
    return round(os.getloadavg()[0], 2)


def _settings(root: Path) -> Any:
    from server.settings import Settings

    return Settings(_env_file=None, data_dir=root / "data", secret_key="bench")


def _setup(ctx: Any, root: Path, args: argparse.Namespace, names: list[str]) -> dict[str, Any]:
    """Scans, a first active version and the corrections (module docstring); their timings."""
    import sqlalchemy as sa

    from server.db import Job, LabelSource, Role
    from server.schemas.projects import ProjectCreate
    from server.services import labels as labels_service
    from server.services import projects as projects_service
    from server.services import scans as scans_service
    from server.services import users as users_service
    from spherelabel.io import write_scan
    from spherelabel.scan import UNLABELLED
    from spherelabel.synthetic import SynthParams, generate_scan
    from workers.dispatch import run_job

    t0 = time.perf_counter()
    params = SynthParams(step_v_deg=args.step, step_h_deg=args.step)
    files = []
    for seed in range(args.scans):
        path = root / f"synth_{seed}_{args.step:g}.ply"
        if not path.exists():
            write_scan(generate_scan("mangrove", seed, params), path)
        files.append(path)
    t_synth = time.perf_counter() - t0
    with ctx.db.session_factory() as session:
        user = users_service.create_user(session, name="bench", role=Role.curator, password=None)
        project = projects_service.create_project(
            session,
            body=ProjectCreate(
                name="bench-loop",
                grid={"step_v_deg": args.step, "step_h_deg": args.step},
                stacks=[args.stack],
            ),
            user=user,
        )
        for path in files:
            writer = ctx.storage.writer()
            writer.write(path.read_bytes())
            scans_service.register_file(
                session,
                ctx.storage,
                ctx.settings,
                project_id=project.id,
                writer=writer,
                filename=path.name,
                name=path.stem,
                user=user,
            )
        jobs = list(session.scalars(sa.select(Job.id).where(Job.project_id == project.id)))
        project_id, user_id = project.id, user.id
    t1 = time.perf_counter()
    for job_id in jobs:
        run_job(ctx, job_id)
    t_ingest = time.perf_counter() - t1
    t2 = time.perf_counter()
    _first_version(ctx, project_id, names, args)
    t_v1 = time.perf_counter() - t2
    from server.db import Scan

    with ctx.db.session_factory() as session:
        for scan in session.scalars(sa.select(Scan).where(Scan.project_id == project_id)):
            row = labels_service.head(session, scan)
            if row is None:
                raise ConfigError(f"scan {scan.name} did not ingest: {scan.error}")
            mask = labels_service.load_mask(ctx.storage, row).copy()
            sectors = np.random.default_rng(scan.id).permutation(SECTORS)[: SECTORS // 2]
            keep = np.isin(np.arange(mask.shape[1]) * SECTORS // mask.shape[1], sectors)
            mask[:, ~keep] = UNLABELLED
            labels_service.save_version(
                session,
                ctx.storage,
                scan=scan,
                base_version=row.version,
                mask=mask,
                verified=None,
                author_id=user_id,
                source=LabelSource.manual,
                message="corrected sectors",
            )
    return {
        "project_id": project_id,
        "synth_s": round(t_synth, 2),
        "ingest_s": round(t_ingest, 2),
        "first_version_s": round(t_v1, 2),
    }


def _first_version(ctx: Any, project_id: int, names: list[str], args: argparse.Namespace) -> None:
    """One epoch of every member on the ground truth of two scans, registered and promoted."""
    import sqlalchemy as sa

    from models.registry import get_member_spec
    from models.tiling import TileParams
    from models.train import TrainParams, train_member
    from server.db import Project, Scan
    from server.services import models as models_service
    from server.services import projects as projects_service
    from workers.samples import labelled_sample

    with ctx.db.session_factory() as session:
        project = session.get(Project, project_id)
        schema = projects_service.class_schema(project)
        scans = list(session.scalars(sa.select(Scan).where(Scan.project_id == project_id)))[:2]
        samples = [labelled_sample(session, ctx.storage, s, label_version=1) for s in scans]
    members = []
    with tempfile.TemporaryDirectory() as tmp:
        for i, name in enumerate(names):
            out = Path(tmp) / f"{name}.pt"
            params = TrainParams(epochs=1, seed=i, device="cpu", tiles=TileParams())
            result = train_member(
                name, samples, [], schema=schema, stack=args.stack, params=params, out=out
            )
            spec = get_member_spec(name)
            members.append(
                {
                    "name": name,
                    "arch": spec.arch,
                    "encoder": spec.encoder,
                    "stack": result.meta.inputs.stack,
                    "seed": i,
                    "weights_sha256": ctx.storage.put_file(out).sha256,
                }
            )
    with ctx.db.session_factory() as session:
        row = models_service.register_model_version(
            session, project_id=project_id, members=members, name="bench first version"
        )
        models_service.promote(session, model_id=row.id)


def _start_worker(
    settings: Any, root: Path, threads: int, concurrency: int, stack: ExitStack
) -> Path:
    """A ``spherelabel worker`` process (own process group), once its slots have loaded torch."""
    log = root / "worker.log"
    env = {k: v for k, v in os.environ.items() if not k.startswith("SPHERELABEL_")}
    env.update(
        SPHERELABEL_DATA_DIR=str(settings.data_dir),
        SPHERELABEL_SECRET_KEY="bench",
        SPHERELABEL_WORKER_DEVICE="cpu",
        SPHERELABEL_WORKER_THREADS=str(threads),
        SPHERELABEL_WORKER_POLL_S="0.2",
    )
    fh = stack.enter_context(log.open("wb"))
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "app.main",
            "worker",
            "--concurrency",
            str(concurrency),
            "-v",
        ],
        env=env,
        cwd=root,
        stdout=fh,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )

    def stop() -> None:
        if proc.poll() is None:
            os.killpg(proc.pid, 2)  # SIGINT: finish and exit
            try:
                proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, 9)
                proc.wait()

    stack.callback(stop)
    deadline = time.monotonic() + 300
    while log.read_bytes().count(b"slot ready") < concurrency:
        if proc.poll() is not None or time.monotonic() > deadline:
            raise ConfigError("the benchmark's worker did not start", path=log)
        time.sleep(0.2)
    return log


def _wait(ctx: Any, job_id: int, timeout_s: float = 3600) -> Any:
    from server.db import Job

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with ctx.db.session_factory() as session:
            job = session.get(Job, job_id)
            if job is not None and job.status.finished:
                session.expunge(job)
                return job
        time.sleep(0.2)
    raise ConfigError(f"job {job_id} did not finish in {timeout_s} s")


def _phases(ctx: Any, parent: Any) -> tuple[dict[str, float], list[Any], list[Any]]:
    from server.db import Job
    from workers.member_jobs import child_ids

    with ctx.db.session_factory() as session:
        members = [session.get(Job, i) for i in child_ids(parent)]
    ids = parent.result.get("predict_job_ids") or [parent.result.get("predict_job_id")]
    predicts = [_wait(ctx, i) for i in ids if i is not None]

    def dt(a: Any, b: Any) -> float:
        return round((b - a).total_seconds(), 2)

    first = min(m.started_at for m in members)
    last = max(m.finished_at for m in members)
    phases = {
        "queue wait": dt(parent.created_at, parent.started_at),
        "plan": dt(parent.started_at, first),
        "members (training)": dt(first, last),
        "join (score, register, promote)": dt(last, parent.finished_at),
    }
    end = parent.finished_at
    if predicts:
        start = min(p.started_at for p in predicts)
        end = max(p.finished_at for p in predicts)
        phases["refresh: queue wait"] = dt(parent.finished_at, start)
        phases[f"refresh: predictions + review queue ({len(predicts)} job(s))"] = dt(start, end)
    phases["loop total"] = dt(parent.created_at, end)
    return phases, members, predicts


def _baseline(ctx: Any, parent: Any, args: argparse.Namespace) -> dict[str, float]:
    """The loop's member trainings called directly (same plan), seconds per member."""
    from models.train import train_member
    from server.db import Project, Scan
    from server.services import projects as projects_service
    from workers.member_jobs import stored_plan
    from workers.samples import labelled_sample
    from workers.training import member_params

    plan = stored_plan(parent)
    with ctx.db.session_factory() as session:
        schema = projects_service.class_schema(session.get(Project, parent.project_id))

        def load(refs: list[Any]) -> list[Any]:
            return [
                labelled_sample(
                    session,
                    ctx.storage,
                    session.get(Scan, e.scan_id),
                    label_version=e.label_version,
                )
                for e in refs
            ]

        train, val = load(plan.train), load(plan.val)
    out: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for spec in plan.members:
            init = spec.init_sha256
            params = member_params(plan.params, seed=spec.seed, device="cpu")
            t0 = time.perf_counter()
            train_member(
                spec.name,
                train,
                val,
                schema=schema,
                stack=plan.stack,
                params=params,
                init_from=ctx.storage.path(init) if init else None,
                out=Path(tmp) / f"{spec.name}.pt",
            )
            out[spec.name] = round(time.perf_counter() - t0, 2)
    return out


def run_loop_bench(args: argparse.Namespace) -> int:
    import torch

    from contracts.jobs import TrainPayload
    from contracts.queue import enqueue_job
    from models.registry import parse_member_list
    from server.db import JobType
    from server.db.migrate import upgrade
    from server.services import jobs as jobs_service
    from workers.config import WorkerConfig
    from workers.context import WorkerContext

    names = parse_member_list(args.members)
    torch.set_num_threads(args.threads)
    with ExitStack() as stack:
        root = args.work or Path(stack.enter_context(tempfile.TemporaryDirectory()))
        root.mkdir(parents=True, exist_ok=True)
        settings = _settings(root / f"run-{time.strftime('%H%M%S')}")
        settings.data_dir.mkdir(parents=True)
        ctx = WorkerContext(settings, WorkerConfig(_env_file=None, device="cpu"))
        upgrade(ctx.db.engine)
        loads = {"start": _load()}
        setup = _setup(ctx, root, args, names)
        ctx.close()
        worker_stack = stack.enter_context(ExitStack())
        _start_worker(
            settings, settings.data_dir.parent, args.threads, args.concurrency, worker_stack
        )
        loads["loop start"] = _load()
        # promote=always: the refresh runs whatever the scores; the comparison is still made
        options = {
            "member_names": names,
            "stack": args.stack,
            "val_fraction": 0.2,
            "promote": "always",
        }
        with ctx.db.session_factory() as session:
            job = jobs_service.new_job(
                type=JobType.train,
                payload=TrainPayload(
                    project_id=setup["project_id"], epochs=args.epochs, options=options
                ),
                user=None,
                project_id=setup["project_id"],
            )
            session.add(job)
            session.commit()
            parent_id = job.id
        enqueue_job(settings.huey_url, parent_id)
        parent = _wait(ctx, parent_id)
        if parent.status.value != "succeeded":
            raise ConfigError(f"the loop's train job {parent.status.value}: {parent.message}")
        phases, members, predicts = _phases(ctx, parent)
        loads["loop end"] = _load()
        worker_stack.close()  # stop the worker: the baseline has the cores to itself
        direct = _baseline(ctx, parent, args)
        loads["end"] = _load()
        queued = {
            m.payload["member"]: round((m.finished_at - m.started_at).total_seconds(), 2)
            for m in members
        }
        ctx.close()
    total_direct = sum(direct.values())
    results = {
        "params": {k: v for k, v in vars(args).items() if k not in ("func", "json", "work")},
        "setup": setup,
        "phases_s": phases,
        "members_queue_s": queued,
        "members_direct_s": direct,
        "train_overhead": round(phases["members (training)"] / total_direct, 3),
        "decision": parent.result.get("decision"),
        "val_miou": _rounded(parent.result.get("val_miou")),
        "active_val_miou": _rounded(parent.result.get("active_val_miou")),
        "version": parent.result.get("version"),
        "review_items": sum(p.result.get("review_items", 0) for p in predicts)
        if predicts
        else None,
        "load_average": loads,
    }
    rows = [[name, s, ""] for name, s in phases.items()]
    rows += [
        [f"  member {n} (queue / direct)", queued[n], f"{queued[n] / direct[n]:.2f}×"]
        for n in direct
    ]
    rows.append(["direct train_member, all members (baseline)", round(total_direct, 2), "1×"])
    table = markdown_table(["phase", "wall s", "vs direct"], rows)
    notes = (
        f"{args.scans} corrected synthetic scans at {args.step}°, members {', '.join(names)} on "
        f"stack {args.stack}, {args.epochs} epoch(s), warm start from the active version, "
        f"{args.threads} torch thread(s) per slot, one worker process "
        f"(`spherelabel worker --concurrency {args.concurrency}`, embedded SQLite database and "
        "queue); the baseline trains the members one after the other in one process. Goal: loop "
        "total <= 300 s. Setup (not in the loop): synthesis "
        f"{setup['synth_s']} s, ingest {setup['ingest_s']} s, first version "
        f"{setup['first_version_s']} s. Result: version {results['version']} (promote=always, "
        f"so the refresh always runs), validation mIoU {results['val_miou']} vs "
        f"{results['active_val_miou']} of the active version; {results['review_items']} review "
        f"item(s). Members phase / "
        f"direct training = {results['train_overhead']}. Load average (1 min): "
        + ", ".join(f"{k} {v}" for k, v in loads.items())
        + " (2 cores shared with other work: compare ratios, not absolute times)."
    )
    print(table)
    print(json.dumps({"phases_s": phases, "train_overhead": results["train_overhead"]}))
    if args.no_docs:
        if args.json:
            Path(args.json).write_text(json.dumps(results, indent=2, default=str))
        return 0
    write_results("loop", results, table, json_path=args.json, notes=notes)
    return 0
