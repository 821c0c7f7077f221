"""``spherelabel bench ingest``: the worker's ingest of uploaded scans, as a campaign meets it.

Per worker concurrency C: a fresh data dir (SQLite, embedded queue), uvicorn on loopback, ``scans``
synthetic mangrove scans (about 0.7 M points each at the default 0.25°) uploaded with the client,
which queues one ingest job per scan (read, scanner pose, projection, features, every stack, the
maps' previews, storing the artefacts). Only then is ``spherelabel worker --concurrency C`` started,
so its start-up is not an ingest's. Reported per C: each job's worker time (started → finished in
the jobs table, median and max), the wall time from the first start to the last finish, and the
cores in use over that wall (CPU seconds of the worker's process tree / wall). Anchor, same run:
pgeof's radius search + descriptors alone on the first scan's points (what the ingest's features
stand against, without its reading, maps or writing).
"""

from __future__ import annotations

import os
import secrets
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from datetime import datetime
from pathlib import Path
from typing import Any

from spherelabel.errors import ConfigError

from .project_bench import _pgeof_anchor
from .report import markdown_table, write_results
from .upload_bench import _curator_token, _server, _synth

GOALS = {"ingest_worker_s": 5.0, "cores_in_use_at_concurrency_2": 1.6}
_POLL_S = 0.2


def _tree_cpu(pid: int) -> float:
    """CPU seconds (user + system) of a process and its live children."""
    import psutil

    try:
        root = psutil.Process(pid)
        procs = [root, *root.children(recursive=True)]
    except psutil.NoSuchProcess:
        return 0.0
    total = 0.0
    for p in procs:
        try:
            t = p.cpu_times()
            total += t.user + t.system + t.children_user + t.children_system
        except psutil.NoSuchProcess:
            continue
    return total


def _seconds(a: datetime | None, b: datetime | None) -> float:
    if a is None or b is None:
        raise RuntimeError("an ingest job finished without its start or end time")
    return (b - a).total_seconds()


def _one_concurrency(
    files: list[Path], concurrency: int, work: Path, timeout_s: float
) -> dict[str, Any]:
    """Upload ``files`` into a fresh app, then let a worker of ``concurrency`` slots ingest them."""
    from client.api import Client
    from client.uploads import upload_batch

    data = work / f"data-c{concurrency}"
    secret = secrets.token_urlsafe(24)
    with _server(data, secret, work / f"server-c{concurrency}.log") as base:
        token = _curator_token(data, secret)
        with Client(base, token) as api:
            pid = api.create_project({"name": f"ingest-c{concurrency}"}).id
            upload_batch(api, pid, files)
            env = {**os.environ, "SPHERELABEL_DATA_DIR": str(data)}
            env["SPHERELABEL_SECRET_KEY"] = secret
            env.pop("SPHERELABEL_DATABASE_URL", None)
            env.pop("SPHERELABEL_QUEUE_URL", None)
            argv = [sys.executable, "-m", "app.main", "worker", "--concurrency", str(concurrency)]
            with (work / f"worker-c{concurrency}.log").open("ab") as log:
                worker = subprocess.Popen(
                    argv, env=env, stdout=log, stderr=log, start_new_session=True
                )
            try:
                # (the worker's CPU seconds, the clock) when the first job has started
                started: tuple[float, float] | None = None
                deadline = time.monotonic() + timeout_s
                while True:
                    jobs = api.jobs(project_id=pid, type="ingest")
                    if started is None and any(j.status != "queued" for j in jobs):
                        started = _tree_cpu(worker.pid), time.perf_counter()
                    if jobs and all(j.status in ("succeeded", "failed", "cancelled") for j in jobs):
                        break
                    if worker.poll() is not None or time.monotonic() > deadline:
                        raise RuntimeError(f"the worker stopped or timed out (see {work})")
                    time.sleep(_POLL_S)
                cpu1, t1 = _tree_cpu(worker.pid), time.perf_counter()
            finally:
                os.killpg(worker.pid, 15)
                worker.wait(30)
    bad = [j for j in jobs if j.status != "succeeded"]
    if bad:
        raise RuntimeError(f"ingest job {bad[0].id} {bad[0].status}: {bad[0].message}")
    per_job = [_seconds(j.started_at, j.finished_at) for j in jobs]
    first = min(j.started_at for j in jobs if j.started_at is not None)
    last = max(j.finished_at for j in jobs if j.finished_at is not None)
    wall = (last - first).total_seconds()
    assert started is not None  # set at the latest on the poll that saw every job finished
    cpu_s, polled = cpu1 - started[0], t1 - started[1]
    return {
        "concurrency": concurrency,
        "jobs": len(jobs),
        "job_s": per_job,
        "job_median_s": statistics.median(per_job),
        "job_max_s": max(per_job),
        "wall_s": wall,
        "cpu_s": cpu_s,
        "cores_in_use": cpu_s / polled if polled > 0 else 0.0,
    }


def run_ingest_benchmark(
    *, scans: int, step: float, concurrency: list[int], json_path: str | None
) -> int:
    if scans < 1 or not concurrency or min(concurrency) < 1:
        raise ConfigError("give --scans ≥ 1 and --concurrency of slots ≥ 1")
    work = Path(tempfile.mkdtemp(prefix="sl-bench-ingest-"))
    load_before = os.getloadavg()
    try:
        folder = work / "campaign"
        folder.mkdir()
        print(f"bench ingest: synthesising {scans} scans at {step:g}° …", file=sys.stderr)
        files = _synth(folder, scans, step)
        runs = []
        for c in concurrency:
            print(f"bench ingest: worker --concurrency {c} …", file=sys.stderr)
            runs.append(_one_concurrency(files, c, work, timeout_s=600 + 120 * scans))
        print("bench ingest: anchor (pgeof) …", file=sys.stderr)
        anchor = _pgeof_anchor(files[0], work, 3)
        points = int(anchor["points"])  # the anchor read the first scan already
    finally:
        shutil.rmtree(work, ignore_errors=True)
    load_after = os.getloadavg()
    rows = [
        [
            f"worker --concurrency {r['concurrency']}",
            r["jobs"],
            f"{r['job_median_s']:.2f}",
            f"{r['job_max_s']:.2f}",
            f"{r['wall_s']:.2f}",
            f"{r['cores_in_use']:.2f}",
            f"{r['job_median_s'] / anchor['total_s']:.2f}×",
        ]
        for r in runs
    ]
    rows.append(["anchor: pgeof search + descriptors", 1, f"{anchor['total_s']:.2f}", "–", "–",
                 "–", "1×"])  # fmt: skip
    table = markdown_table(
        ["case", "scans", "worker s per ingest (median)", "max", "wall s (all)", "cores in use",
         "median / pgeof"],
        rows,
    )  # fmt: skip
    notes = (
        f"`spherelabel bench ingest --scans {scans} --step {step:g} --concurrency "
        f"{','.join(map(str, concurrency))}`: {scans} synthetic mangrove scans at {step:g}° "
        f"({points:,} points in the first) uploaded with the client to uvicorn (SQLite, embedded "
        "queue), then ingested by a `spherelabel worker` started afterwards (read, pose, "
        "projection, features, every stack, artefacts stored; no previews: the server renders "
        "each on its first request). Worker time per ingest = "
        "the job's started → finished; cores in use = the worker process tree's CPU seconds over "
        f"the ingest wall (2 cores here). Goals: ≤ {GOALS['ingest_worker_s']:g} s of worker time "
        "per 0.8 M-point scan; several scans' ingests use both cores. Anchor (same run): pgeof's "
        "radius search + descriptors alone on the first scan's points. Load average (1 min) "
        f"{load_before[0]:.2f} before, {load_after[0]:.2f} after."
    )
    results = {"scans": scans, "step_deg": step, "points": points, "runs": runs,
               "anchor": anchor, "goals": GOALS, "load": [load_before, load_after]}  # fmt: skip
    write_results("ingest", results, table, json_path=json_path, notes=notes)
    print(table)
    return 0
