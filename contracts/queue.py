"""The job queue on Huey: SQLite storage embedded by default, Redis for ``redis://`` URLs.

The queue only carries job ids (one task, ``run_job(job_id)``); the ``jobs`` table is the source
of truth. Huey delivers at most once — a worker killed after taking a task loses it — so the
reaper (``workers.sweep``) re-enqueues queued jobs the queue no longer holds and running jobs whose
heartbeat went stale, and every task claims its row with a conditional UPDATE first, which makes a
duplicate delivery a no-op.

``settings.huey_url`` picks the storage: ``sqlite:///ABS/PATH`` (default ``data_dir/queue.db``, no
extra server; every worker on the machine shares the file) or ``redis://host:port/db`` (workers on
several machines share it). An optional ``?queue=NAME`` names the queue inside that storage
(default ``spherelabel``), so separate deployments or test runs can share one Redis.

The API process calls ``enqueue_job(settings.huey_url, job_id)`` after it commits a job row; that
imports Huey only (no torch, no database, nothing of ``workers``).
"""

from __future__ import annotations

from collections.abc import Callable
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING
from urllib.parse import parse_qsl, urlencode, urlsplit, urlunsplit

from spherelabel.errors import ConfigError

if TYPE_CHECKING:
    from huey import Huey

DEFAULT_QUEUE = "spherelabel"
TASK_NAME = "run_job"

JobRunner = Callable[[int], None]
"""What a consumer does with a job id taken from the queue."""


def parse_queue_url(url: str) -> tuple[str, str, str]:
    """``(backend, target, queue name)``: ``("sqlite", file path, name)`` or ``("redis", URL
    without the queue parameter, name)``; ConfigError for any other scheme."""
    parts = urlsplit(url)
    query = parse_qsl(parts.query, keep_blank_values=True)
    names = [v for k, v in query if k == "queue"]
    name = names[-1] if names else DEFAULT_QUEUE
    if not name or not name.replace("-", "").replace("_", "").isalnum():
        raise ConfigError(f"queue name {name!r} in {url!r}: use letters, digits, - and _")
    rest = urlencode([(k, v) for k, v in query if k != "queue"])
    if parts.scheme == "sqlite":
        path = parts.path[1:]  # as in SQLAlchemy: sqlite:///rel.db, sqlite:////abs/path.db
        if not path or parts.netloc:
            raise ConfigError(f"queue URL {url!r} names no file", hint="sqlite:////abs/queue.db")
        return "sqlite", path, name
    if parts.scheme in ("redis", "rediss", "unix"):
        return "redis", urlunsplit(parts._replace(query=rest)), name
    raise ConfigError(
        f"unsupported queue URL {url!r}",
        hint="leave SPHERELABEL_QUEUE_URL empty (embedded SQLite) or give redis://host:6379/0",
    )


def build_huey(url: str, *, runner: JobRunner | None = None, poll_s: float = 1.0) -> Huey:
    """A Huey instance on ``url`` with the ``run_job`` task registered.

    ``runner`` executes a job id; an instance built without one (the API's) can only enqueue.
    """
    from huey import RedisHuey, SqliteHuey

    backend, target, name = parse_queue_url(url)
    huey: Huey
    if backend == "sqlite":
        Path(target).parent.mkdir(parents=True, exist_ok=True)
        huey = SqliteHuey(name, filename=target, results=False, timeout=30, utc=True)
    else:
        huey = RedisHuey(
            name, url=target, results=False, blocking=True, read_timeout=max(poll_s, 0.1), utc=True
        )

    def run_job(job_id: int) -> None:
        if runner is None:
            raise RuntimeError("this queue handle only enqueues; run `spherelabel worker`")
        runner(int(job_id))

    run_job.__module__ = __name__  # the registry key names the task, here and in every worker
    huey.task(name=TASK_NAME)(run_job)
    return huey


@lru_cache(maxsize=8)
def _enqueuer(url: str) -> Huey:
    return build_huey(url)


def enqueue(huey: Huey, job_id: int, *, delay_s: float = 0.0) -> None:
    """Put job ``job_id`` on ``huey``'s queue (the row must be committed, status queued);
    with ``delay_s`` it waits in Huey's schedule that long first."""
    from huey.utils import normalize_time

    task_class = huey._registry.string_to_task(f"{__name__}.{TASK_NAME}")
    eta = normalize_time(delay=delay_s, utc=huey.utc) if delay_s > 0 else None
    huey.enqueue(task_class((int(job_id),), {}, eta=eta))


def enqueue_job(queue_url: str, job_id: int) -> None:
    """Queue job ``job_id`` on the queue at ``queue_url`` (``Settings.huey_url``): what the API
    calls after commit.

    If this fails (the queue is down) the row stays queued and the next sweep enqueues it.
    """
    enqueue(_enqueuer(queue_url), job_id)


def queued_job_ids(huey: Huey) -> set[int]:
    """Job ids waiting in the queue or its schedule (what a sweep must not enqueue again)."""
    found: set[int] = set()
    for task in [*huey.pending(), *huey.scheduled()]:
        if task.name == TASK_NAME and task.args:
            found.add(int(task.args[0]))
    return found


def queue_problem(url: str, *, timeout_s: float = 2.0) -> str | None:
    """None when the queue at ``url`` answers within ``timeout_s``, else one line saying why
    (what ``/health`` reports; needs Huey's backend libraries only)."""
    try:
        backend, target, _ = parse_queue_url(url)
        if backend == "sqlite":
            import sqlite3

            with sqlite3.connect(target, timeout=timeout_s) as conn:
                conn.execute("SELECT 1")
            return None
        import redis

        client = redis.Redis.from_url(
            target, socket_connect_timeout=timeout_s, socket_timeout=timeout_s
        )
        try:
            client.ping()
        finally:
            client.close()
        return None
    except Exception as exc:  # the backend's own error types: any means it does not answer
        text = str(exc).strip().splitlines()
        return f"{type(exc).__name__}: {text[0] if text else 'no answer'}"
