"""Worker fixtures: two deployments, real queues, small ingested synthetic scans.

``embedded``: SQLite database + Huey's SQLite queue file (the default, no server).
``services``: PostgreSQL + Redis at 127.0.0.1 (skipped locally without them, required on CI).

Per backend and session, three synthetic mangrove scans on a 1° grid (135 × 360) are ingested
once into a template project; their imported ground truth is label version 1, and two of them
get a partial human version 2 (the lower half of their rows labelled). Each test clones the
template into a fresh project (rows only: the blobs are content-addressed and shared) and gets its
own queue, so tests never see each other's jobs, versions or review items.
"""

from __future__ import annotations

import os
import time
import uuid
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import pytest
import sqlalchemy as sa

from contracts.queue import build_huey
from server.db import (
    Artefact,
    Job,
    JobStatus,
    JobType,
    LabelSource,
    LabelVersion,
    Project,
    Role,
    Scan,
)
from server.db.members import ProjectMember
from server.db.migrate import upgrade
from server.schemas.projects import ProjectCreate
from server.services import jobs as jobs_service
from server.services import labels as labels_service
from server.services import projects as projects_service
from server.services import scans as scans_service
from server.services import users as users_service
from server.settings import Settings
from spherelabel.review import ReviewParams
from spherelabel.scan import UNLABELLED
from tests.conftest import fresh_database as shared_fresh_database
from tests.conftest import need_service
from workers.config import WorkerConfig
from workers.context import WorkerContext
from workers.dispatch import run_job

GRID = {"step_v_deg": 1.0, "step_h_deg": 1.0}
FEATURES = {"radius": 0.5, "max_neighbors": 20}
STACKS = ["IRZ", "N3", "CAP"]
TINY = {
    "member_names": ["unet_tiny", "unet_tiny"],
    "stack": "IRZ",
    "n_tiles": 3,
    "buffer": 16,
    "batch_size": 3,
}
"""Train options of the tests: two tiny members on the 3-channel stack."""

BACKENDS = ["embedded", "services"]


def unique(prefix: str) -> str:
    return f"{prefix}-{uuid.uuid4().hex[:10]}"


def fresh_database(backend: str, folder: Path) -> AbstractContextManager[str]:
    """A scratch database of the worker backend: embedded SQLite or the PostgreSQL service."""
    return shared_fresh_database(
        "sqlite" if backend == "embedded" else "postgresql", folder, prefix="sl_wtest"
    )


def queue_url(backend: str, folder: Path) -> str:
    name = unique("t").replace("-", "_")
    if backend == "embedded":
        return f"sqlite:///{folder / f'{name}.db'}"
    need_service("Redis", 6379)
    return f"redis://127.0.0.1:6379/0?queue={name}"


def fast_config(**overrides: Any) -> WorkerConfig:
    """Fast heartbeats and sweeps; ignores SPHERELABEL_WORKER_* of the environment."""
    base: dict[str, Any] = {
        "heartbeat_s": 0.2,
        "stale_after_s": 2.0,
        "sweep_s": 0.5,
        "poll_s": 0.1,
        "progress_every_s": 0.0,
        "device": "cpu",
        "threads": 1,
        "worker_type": "thread",
        "max_attempts": 2,
        # the test scans are coarse grids: regions of the default 50 px minimum may not exist there
        "review": ReviewParams(min_area=4, open_radius=0),
    }
    return WorkerConfig(_env_file=None, **(base | overrides))


@pytest.fixture(autouse=True, scope="session")
def _one_thread() -> None:
    import torch

    torch.set_num_threads(1)


@dataclass
class Deployment:
    backend: str
    settings: Settings
    root: Path
    template_id: int
    user_id: int


@pytest.fixture(scope="session", params=BACKENDS)
def deployment(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[Deployment]:
    backend = str(request.param)
    root = tmp_path_factory.mktemp(backend)
    with fresh_database(backend, root) as url:
        settings = Settings(
            _env_file=None,
            data_dir=root / "data",
            database_url=url,
            queue_url=queue_url(backend, root),
            secret_key="test-secret-key",
        )
        ctx = WorkerContext(settings, fast_config())
        upgrade(ctx.db.engine)
        template, user = _template(ctx, root)
        ctx.close()
        yield Deployment(backend, settings, root, template, user)


def _template(ctx: WorkerContext, root: Path) -> tuple[int, int]:
    from spherelabel.io import write_scan
    from spherelabel.synthetic import SynthParams, generate_scan

    params = SynthParams(step_v_deg=1.0, step_h_deg=1.0)
    with ctx.db.session_factory() as session:
        user = users_service.create_user(
            session, name=unique("curator"), role=Role.curator, password=None
        )
        project = projects_service.create_project(
            session,
            body=ProjectCreate(
                name=unique("template"), grid=GRID, features=FEATURES, stacks=STACKS
            ),
            user=user,
        )
        scans = []
        for seed in range(3):
            path = write_scan(generate_scan("mangrove", seed, params), root / f"s{seed}.ply")
            writer = ctx.storage.writer()
            writer.write(path.read_bytes())
            scans += scans_service.register_file(
                session,
                ctx.storage,
                ctx.settings,
                project_id=project.id,
                writer=writer,
                filename=path.name,
                name=f"scan{seed}",
                user=user,
            )
        jobs = list(session.scalars(sa.select(Job.id).where(Job.project_id == project.id)))
        project_id, user_id = project.id, user.id
    for job_id in jobs:
        run_job(ctx, job_id)
    with ctx.db.session_factory() as session:
        for scan in session.scalars(sa.select(Scan).where(Scan.project_id == project_id)):
            assert scan.head_version == 1, scan.error
            if scan.name == "scan0":
                continue  # stays fully labelled
            row = labels_service.head(session, scan)
            assert row is not None
            mask = labels_service.load_mask(ctx.storage, row).copy()
            mask[: mask.shape[0] // 2] = UNLABELLED
            labels_service.save_version(
                session,
                ctx.storage,
                scan=scan,
                base_version=1,
                mask=mask,
                verified=None,
                author_id=user_id,
                source=LabelSource.manual,
                message="half corrected",
                edit=labels_service.Edit(tool="brush", active_seconds=3.0),
            )
    return project_id, user_id


def clone_project(ctx: WorkerContext, template_id: int) -> int:
    """A new project with copies of the template's scan, artefact and label rows."""
    with ctx.db.session_factory() as session:
        src = session.get(Project, template_id)
        assert src is not None
        project = Project(
            name=unique("proj"),
            class_schema=src.class_schema,
            grid=src.grid,
            features=src.features,
            maps=src.maps,
            created_by_id=src.created_by_id,
        )
        session.add(project)
        session.flush()
        for m in session.scalars(
            sa.select(ProjectMember).where(ProjectMember.project_id == template_id)
        ):
            session.add(ProjectMember(project_id=project.id, user_id=m.user_id, role=m.role))
        scans = list(session.scalars(sa.select(Scan).where(Scan.project_id == template_id)))
        for s in scans:
            copy = Scan(
                **{c: getattr(s, c) for c in _columns(Scan, "id", "project_id")},
                project_id=project.id,
            )
            session.add(copy)
            session.flush()
            for a in session.scalars(
                sa.select(Artefact).where(
                    Artefact.scan_id == s.id, Artefact.prediction_id.is_(None)
                )
            ):
                session.add(
                    Artefact(
                        **{c: getattr(a, c) for c in _columns(Artefact, "id", "scan_id")},
                        scan_id=copy.id,
                    )
                )
            for v in session.scalars(sa.select(LabelVersion).where(LabelVersion.scan_id == s.id)):
                session.add(
                    LabelVersion(
                        **{c: getattr(v, c) for c in _columns(LabelVersion, "id", "scan_id")},
                        scan_id=copy.id,
                    )
                )
        session.commit()
        return project.id


def _columns(model: type[Any], *skip: str) -> list[str]:
    return [c.key for c in sa.inspect(model).columns if c.key not in skip]


@dataclass
class Env:
    """One test's world: its context, queue (runner handle) and cloned project."""

    ctx: WorkerContext
    huey: Any
    project_id: int
    user_id: int
    backend: str

    def scans(self) -> list[Scan]:
        with self.ctx.db.session_factory() as session:
            q = sa.select(Scan).where(Scan.project_id == self.project_id).order_by(Scan.id)
            return list(session.scalars(q))

    def submit(self, type: JobType, payload: Any, *, scan_id: int | None = None) -> int:
        """A queued job row, enqueued (what the API's job creation plus enqueue_job does)."""
        with self.ctx.db.session_factory() as session:
            job = jobs_service.new_job(
                type=type, payload=payload, user=None, project_id=self.project_id, scan_id=scan_id
            )
            session.add(job)
            session.commit()
            job_id = job.id
        self.ctx.enqueue(job_id)
        return job_id

    def job(self, job_id: int) -> Job:
        with self.ctx.db.session_factory() as session:
            job = session.get(Job, job_id)
            assert job is not None
            session.expunge(job)
            return job

    def drain(self, *, timeout_s: float = 120.0, until: Callable[[], bool] | None = None) -> None:
        """Execute queued tasks in this process until no job of the project is unfinished."""
        done = until or self.idle
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for due in self.huey.read_schedule():  # what Huey's scheduler does in a consumer
                self.huey.enqueue(due)
            task = self.huey.dequeue()
            if task is not None:
                self.huey.execute(task)
                continue
            if done():
                return
            time.sleep(0.05)
        raise AssertionError(f"jobs still unfinished after {timeout_s} s: {self.unfinished()}")

    def unfinished(self) -> list[tuple[int, str, str]]:
        with self.ctx.db.session_factory() as session:
            rows = session.scalars(
                sa.select(Job).where(
                    Job.project_id == self.project_id,
                    Job.status.in_([JobStatus.queued, JobStatus.running]),
                )
            )
            return [(j.id, j.type.value, j.status.value) for j in rows]

    def idle(self) -> bool:
        return not self.unfinished()


@pytest.fixture
def env(deployment: Deployment, tmp_path: Path) -> Iterator[Env]:
    settings = deployment.settings.model_copy(
        update={"queue_url": queue_url(deployment.backend, tmp_path)}
    )
    ctx = WorkerContext(settings, fast_config())
    project_id = clone_project(ctx, deployment.template_id)
    huey = build_huey(settings.huey_url, runner=partial(run_job, ctx), poll_s=0.1)
    yield Env(ctx, huey, project_id, deployment.user_id, deployment.backend)
    huey.flush()
    ctx.close()


def worker_env(settings: Settings, **worker: Any) -> dict[str, str]:
    """Environment of a ``spherelabel worker`` subprocess on ``settings``."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("SPHERELABEL_")}
    env.update(
        SPHERELABEL_DATA_DIR=str(settings.data_dir),
        SPHERELABEL_DATABASE_URL=settings.sqlalchemy_url,
        SPHERELABEL_QUEUE_URL=settings.huey_url,
        SPHERELABEL_SECRET_KEY="test-secret-key",
        OMP_NUM_THREADS="1",
    )
    config = {
        "heartbeat_s": 0.3,
        "stale_after_s": 3,
        "sweep_s": 0.5,
        "poll_s": 0.2,
        "device": "cpu",
        "threads": 1,
        "concurrency": 1,
        **worker,
    }
    env.update({f"SPHERELABEL_WORKER_{k.upper()}": str(v) for k, v in config.items()})
    return env
