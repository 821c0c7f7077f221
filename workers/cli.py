"""``spherelabel worker``: the job consumer.

Huey, torch and the database layer are imported inside the handlers, so ``spherelabel --help``
stays fast.
"""

from __future__ import annotations

import argparse
import logging
from typing import Any

from spherelabel.errors import ConfigError


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "worker",
        help="run a job worker (Huey consumer) for ingest, train, predict, refine, export",
        description=(
            "Take jobs from the queue (SPHERELABEL_QUEUE_URL: empty = the SQLite file in the data "
            "dir, redis://host:port/db for workers on several machines) and run them, keeping "
            "each job row current. Also re-queues or fails jobs whose worker died (stale "
            "heartbeat). Worker settings come from SPHERELABEL_WORKER_* variables; the options "
            "below override them. Stop with SIGINT (finish running jobs) or SIGTERM (re-queue "
            "them); send signals to the process group."
        ),
    )
    p.add_argument("--concurrency", type=int, metavar="N", help="jobs run at once (default 1)")
    p.add_argument("--device", metavar="DEV", help="torch device: auto, cpu, cuda, cuda:N")
    p.add_argument(
        "--worker-type",
        choices=["process", "thread"],
        help="one forked process per slot (default) or threads",
    )
    p.add_argument(
        "--threads", type=int, metavar="N", help="CPU threads per slot (torch and numba kernels)"
    )
    p.add_argument("-v", "--verbose", action="store_true", help="log every task")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from pydantic import ValidationError

    from server.settings import get_settings

    from .config import WorkerConfig
    from .consumer import run_worker

    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        format="%(asctime)s %(processName)s %(name)s %(levelname)s: %(message)s",
    )
    logging.getLogger("spherelabel.worker").setLevel(logging.INFO)
    overrides = {
        "concurrency": args.concurrency,
        "device": args.device,
        "worker_type": args.worker_type,
        "threads": args.threads,
    }
    try:
        config = WorkerConfig(**{k: v for k, v in overrides.items() if v is not None})
        settings = get_settings()
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"])
        raise ConfigError(f"worker setting {where}: {first['msg']}") from None
    if config.device.startswith("cuda"):
        _check_cuda(config.device)
    return run_worker(settings, config)


def _check_cuda(device: str) -> None:
    """Fail at start, in a subprocess (this one must not initialise CUDA before forking)."""
    import subprocess
    import sys

    code = (
        f"import sys, torch; torch.device({device!r});"
        " sys.exit(0 if torch.cuda.is_available() else 3)"
    )
    if subprocess.run([sys.executable, "-c", code], check=False).returncode != 0:
        raise ConfigError(f"device {device} is not available", hint="use --device cpu")
