"""``spherelabel worker``: Huey's Consumer in this process, plus the reaper.

Process model (``--worker-type``, default ``process``): Huey forks one worker process per
``--concurrency`` slot. Each training or inference then has its own interpreter — its own torch
thread pool (``threads``, default cores / concurrency), its own CUDA context (the consumer never
imports torch, so nothing CUDA crosses the fork), and a SIGKILL or an out-of-memory kill takes one
job down, which the reaper re-queues. ``thread`` runs the slots as threads of this process
(lighter; for I/O-bound work and tests).

Signals (Huey's): SIGINT waits for running jobs, then exits; SIGTERM interrupts them — each job
goes back to queued for another worker (``jobrun``); a worker process takes no new job after its
first SIGTERM and ignores further ones, so the re-queue completes — and exits; SIGHUP restarts.
In thread mode SIGTERM abandons running jobs (the reaper re-queues them). Worker processes get
SIGKILL when the consumer dies (Linux ``PR_SET_PDEATHSIG``), so killing only the consumer cannot
leave orphans running jobs; on exit the consumer waits ``CHILD_EXIT_S`` for its children, then
kills any left. Operators stop a worker with ``kill -TERM -- -PGID`` (its process group), as
systemd and Docker do.

The reaper (``workers.sweep``) runs once at startup, then every ``sweep_s`` in a thread of this
process with its own queue handle; several workers on several machines sharing the database, the
queue and the data volume may all sweep.
"""

from __future__ import annotations

import ctypes
import logging
import multiprocessing
import os
import signal
import sys
import threading
import time
from functools import partial
from typing import TYPE_CHECKING

from contracts.queue import build_huey, parse_queue_url
from server.db.migrate import upgrade
from server.settings import Settings

from .config import WorkerConfig
from .context import WorkerContext
from .dispatch import run_job
from .jobrun import REQUEUE_DELAY_S
from .sweep import sweep

if TYPE_CHECKING:
    from huey import Huey

log = logging.getLogger("spherelabel.worker")
_PR_SET_PDEATHSIG = 1
CHILD_EXIT_S = 10.0


def _die_with_parent(parent_pid: int) -> None:
    """SIGKILL this process when the consumer dies (Linux; elsewhere a no-op)."""
    if not sys.platform.startswith("linux"):
        return
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    except OSError:
        return
    if os.getppid() != parent_pid:  # it died before prctl took effect
        os.kill(os.getpid(), signal.SIGKILL)


_stopping = threading.Event()
"""Set in a worker process by the first SIGTERM: it takes no new job before it exits."""


def _on_sigterm(huey: Huey, signum: int, frame: object) -> None:
    """Interrupt the running job once (it re-queues itself); later signals are ignored, so
    nothing interrupts that re-queue."""
    if _stopping.is_set():
        return
    _stopping.set()
    if huey._tasks_in_flight:
        raise KeyboardInterrupt


def _init_slot(huey: Huey, config: WorkerConfig, consumer_pid: int) -> None:
    """Huey startup hook, run in every worker process (or thread) before it takes a task."""
    if config.worker_type == "process" and os.getpid() != consumer_pid:
        _die_with_parent(consumer_pid)
        signal.signal(signal.SIGTERM, partial(_on_sigterm, huey))
    import numba
    import torch

    import models.infer
    import models.train  # noqa: F401  (smp and timm take seconds to import: not in a job's time)

    from . import pointclouds, predicting, training, versions  # noqa: F401

    threads = config.slot_threads(os.cpu_count() or 1)
    torch.set_num_threads(threads)
    # numba's OpenMP threads spin while they wait: two slots with a thread per core each would
    # take turns on the cores instead of sharing them (ingest throughput did not grow with slots)
    numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))  # type: ignore[attr-defined]
    log.info(
        "slot ready: torch %s, %d torch / %d numba thread(s)",
        torch.__version__,
        torch.get_num_threads(),
        numba.get_num_threads(),
    )


def _take(ctx: WorkerContext, job_id: int) -> None:
    """The runner of the queue: a worker that is stopping puts the job back instead."""
    if _stopping.is_set():
        ctx.enqueue(job_id, delay_s=REQUEUE_DELAY_S)
        return
    run_job(ctx, job_id)


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0] if text else ''}".rstrip(": ")


def _sweep_loop(ctx: WorkerContext, stop: threading.Event) -> None:
    huey = build_huey(ctx.settings.huey_url, poll_s=ctx.config.poll_s)
    while not stop.wait(ctx.config.sweep_s):
        try:
            sweep(ctx, huey)
        except Exception as exc:  # the database or queue may be briefly away: the next retries
            log.warning("sweep failed (%s); the next one retries", _first_line(exc))


def wait_for_queue(huey: Huey, url: str, *, max_wait_s: float, stop: threading.Event) -> bool:
    """Poll the queue until it answers (True) or ``stop`` is set (False): one line per failed
    try, waiting 1, 2, 4 … up to ``max_wait_s`` seconds between tries."""
    wait = 1.0
    while True:
        try:
            huey.pending_count()
            return True
        except Exception as exc:  # redis' or sqlite's own error types: any means "not there"
            log.warning(
                "queue %s does not answer (%s); retrying in %g s",
                url.split("@")[-1],
                _first_line(exc),
                wait,
            )
        if stop.wait(wait):
            return False
        wait = min(wait * 2, max_wait_s)


def run_worker(settings: Settings, config: WorkerConfig) -> int:
    """Run the consumer until a signal stops it; returns the exit code."""
    from huey.consumer import ConsumerStopped

    parse_queue_url(settings.huey_url)  # a bad URL is a one-line error before anything starts
    ctx = WorkerContext(settings, config)
    settings.data_dir.mkdir(parents=True, exist_ok=True)
    if settings.migrate_on_start:
        upgrade(ctx.db.engine)
    swept = ctx.storage.sweep_temp(min_age_s=settings.temp_max_age_h * 3600)
    if swept.deleted:
        log.info(
            "removed %d temp entries (%.1f MiB) that killed jobs or uploads left",
            swept.deleted,
            swept.deleted_bytes / 2**20,
        )
    startup_huey = build_huey(settings.huey_url, poll_s=config.poll_s)
    stopped = threading.Event()
    previous = signal.signal(signal.SIGTERM, lambda *_: stopped.set())
    try:
        answered = wait_for_queue(
            startup_huey, settings.huey_url, max_wait_s=config.queue_retry_max_s, stop=stopped
        )
    except KeyboardInterrupt:
        answered = False
    finally:
        signal.signal(signal.SIGTERM, previous)
    if not answered:
        log.warning("stopped before the queue answered")
        ctx.close()
        return 0
    report = sweep(ctx, startup_huey)
    log.info(
        "startup sweep: %d re-queued, %d failed, %d enqueued",
        len(report.requeued),
        len(report.failed),
        len(report.enqueued),
    )
    ctx.close()  # no connection of this process may cross the fork into the workers
    huey = build_huey(settings.huey_url, runner=partial(_take, ctx), poll_s=config.poll_s)
    huey.on_startup("spherelabel")(partial(_init_slot, huey, config, os.getpid()))
    consumer = huey.create_consumer(
        workers=config.concurrency,
        worker_type=config.worker_type,
        periodic=False,
        initial_delay=min(0.1, config.poll_s),
        max_delay=config.poll_s,
        check_worker_health=True,
        health_check_interval=5,
    )
    log.info(
        "worker on %s: %d %s slot(s), device %s, queue %s",
        settings.sqlalchemy_url.split("@")[-1],
        config.concurrency,
        config.worker_type,
        config.device,
        settings.huey_url.split("@")[-1],
    )
    consumer.start()
    stop = threading.Event()
    sweeper = threading.Thread(target=_sweep_loop, args=(ctx, stop), name="sweep", daemon=True)
    sweeper.start()
    health = time.monotonic()
    try:
        while True:
            try:
                health = consumer.loop(health)
            except ConsumerStopped:
                break
        huey.notify_interrupted_tasks()
    finally:
        stop.set()
        deadline = time.monotonic() + CHILD_EXIT_S  # let interrupted jobs re-queue themselves
        for child in multiprocessing.active_children():
            child.join(timeout=max(deadline - time.monotonic(), 0.1))
            if child.is_alive():
                child.kill()
        sweeper.join(timeout=10)
    return 0
