"""The load of ``spherelabel bench api``: simulated annotators (an httpx client per process) and
the verification of every scan's label-version chain afterwards."""

from __future__ import annotations

import hashlib
import io
import queue
import random
import threading
import time
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .bench_data import GRID, png_bytes

LAYERS = ["IRZ", "N3", "CAP", "intensity", "mutual_info", "pseudo_label"]


@dataclass
class Record:
    route: str
    ms: float
    status: int


@dataclass
class ClientLog:
    records: list[Record] = field(default_factory=list)
    saves: list[tuple[int, int, str]] = field(default_factory=list)  # scan, version, mask sha
    # compact saves acknowledged: version, row0, col0, (h, w) uint8 patch of class ids
    strokes: list[tuple[int, int, int, np.ndarray]] = field(default_factory=list)
    conflicts: int = 0
    errors: list[str] = field(default_factory=list)


def mask_sha(mask: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(mask, dtype=np.uint8).tobytes()).hexdigest()


def _timed(log: ClientLog, route: str, fn: Any, *args: Any, **kwargs: Any) -> Any:
    t0 = time.perf_counter()
    try:
        r = fn(*args, **kwargs)
    except Exception as exc:  # a dropped connection counts as an error, the run goes on
        log.records.append(Record(route, (time.perf_counter() - t0) * 1000, 599))
        log.errors.append(f"{route}: {type(exc).__name__}: {exc}")
        return None
    log.records.append(Record(route, (time.perf_counter() - t0) * 1000, r.status_code))
    return r


def _save_once(client: Any, log: ClientLog, rng: random.Random, scan_id: int) -> None:
    from PIL import Image

    for _ in range(5):  # on 409: reload, re-apply the stroke, save again
        got = _timed(log, "label_get", client.get, f"/api/v1/scans/{scan_id}/labels")
        if got is None or got.status_code != 200:
            return
        mask = np.array(Image.open(io.BytesIO(got.content)))
        r0, c0 = rng.randrange(0, GRID[0] - 40), rng.randrange(0, GRID[1] - 80)
        mask[r0 : r0 + rng.randrange(5, 40), c0 : c0 + rng.randrange(5, 80)] = rng.randrange(1, 6)
        body = png_bytes(mask)
        put = _timed(
            log,
            "label_save",
            client.put,
            f"/api/v1/scans/{scan_id}/labels",
            files={"mask": ("mask.png", body, "image/png")},
            # strict: the chain check compares each version with the mask sent (a merged save
            # stores more than that; ``bench collab`` measures merging)
            data={"tool": "brush", "active_seconds": "1.5", "merge": "false"},
            headers={"If-Match": got.headers["etag"]},
        )
        if put is None:
            return
        if put.status_code == 200:
            log.saves.append((scan_id, int(put.json()["version"]), mask_sha(mask)))
            return
        if put.status_code != 409:
            log.errors.append(f"label_save {put.status_code}: {put.text[:200]}")
            return
        log.conflicts += 1


def _warm_then_wait(ready: Any, rng: random.Random, think_s: float) -> float:
    """Pass the start barrier twice (everyone warm, then go) and return the go time: the run's
    deadline is ``seconds`` from it. The first action waits a random part of one think time, as
    people do not all click at the same instant (a herd at the go would be the harness's tail)."""
    ready.wait()
    ready.wait()
    go = time.perf_counter()
    time.sleep(think_s * rng.random())
    return go


def _annotator(
    base: str,
    token: str,
    ctx: dict[str, Any],
    ready: Any,
    seconds: float,
    think_s: float,
    seed: int,
) -> ClientLog:
    import httpx

    log = ClientLog()
    rng = random.Random(seed)
    scan_ids = ctx["scan_ids"]
    with httpx.Client(base_url=base, headers={"Authorization": f"Bearer {token}"}, timeout=30) as c:
        for sid in scan_ids:  # warm-up (untimed): every layer once, as a browser would
            for name in LAYERS:
                c.get(f"/api/v1/scans/{sid}/layers/{name}.png")
        deadline = _warm_then_wait(ready, rng, think_s) + seconds
        while time.perf_counter() < deadline:
            sid = rng.choice(scan_ids)
            pick = rng.random()
            if pick < 0.6:
                name = rng.choice(LAYERS)
                r = _timed(log, "layer_png", c.get, f"/api/v1/scans/{sid}/layers/{name}.png")
            elif pick < 0.8:
                _save_once(c, log, rng, sid)
                r = None
            else:
                params = {"project_id": ctx["project_id"], "status": "open", "limit": 50}
                r = _timed(log, "review_queue", c.get, "/api/v1/review", params=params)
            if r is not None and r.status_code >= 400:
                log.errors.append(f"{r.request.url.path} {r.status_code}: {r.text[:200]}")
            time.sleep(think_s * rng.uniform(0.5, 1.5))
    return log


def _static_reader(
    base: str, files: list[str], ready: Any, seconds: float, think_s: float, seed: int
) -> ClientLog:
    """The anchor's client: the same think time, plain GETs of static files."""
    import httpx

    log = ClientLog()
    rng = random.Random(seed)
    with httpx.Client(base_url=base, timeout=30) as c:
        for name in files:
            c.get(f"/{name}")
        deadline = _warm_then_wait(ready, rng, think_s) + seconds
        while time.perf_counter() < deadline:
            _timed(log, "anchor", c.get, f"/{rng.choice(files)}")
            time.sleep(think_s * rng.uniform(0.5, 1.5))
    return log


_CLIENTS: dict[str, Callable[..., ClientLog]] = {"annotator": _annotator, "static": _static_reader}


def _client_process(
    kind: str | Callable[..., ClientLog], index: int, kwargs: dict[str, Any], ready: Any, out: Any
) -> None:
    try:
        log = (_CLIENTS[kind] if isinstance(kind, str) else kind)(ready=ready, **kwargs)
    except Exception as exc:  # reported, not raised: the parent must not wait forever
        ready.abort()
        log = ClientLog(errors=[f"client {index}: {type(exc).__name__}: {exc}"])
    out.put((index, log))


def run_clients(
    kind: str | Callable[..., ClientLog], jobs: list[dict[str, Any]]
) -> tuple[list[ClientLog], float]:
    """One process per simulated user (``kind``: annotator, static or a module-level client
    function; ``jobs``: each user's
    keyword arguments), so that no user's latency includes another one's turn at a GIL.
    Every process warms up, then all start together; returns the logs and the wall time."""
    import multiprocessing as mp

    spawn = mp.get_context("spawn")  # no fork of a process that holds threads or sockets
    ready = spawn.Barrier(len(jobs) + 1)
    out = spawn.Queue()
    procs = [
        spawn.Process(target=_client_process, args=(kind, i, job, ready, out), daemon=True)
        for i, job in enumerate(jobs)
    ]
    for p in procs:
        p.start()
    logs: list[ClientLog] = [ClientLog() for _ in jobs]
    try:
        ready.wait()  # all warm
        t0 = time.perf_counter()
        ready.wait()  # go
    except threading.BrokenBarrierError:
        t0 = time.perf_counter()  # a client failed during warm-up: collect what was reported
    for _ in procs:
        try:
            index, log = out.get(timeout=600)
        except queue.Empty:  # a client died without reporting: the run is an error
            logs.append(ClientLog(errors=["a client process died without a report"]))
            break
        logs[index] = log
    elapsed = time.perf_counter() - t0
    for p in procs:
        p.join()
    return logs, elapsed


def verify(base: str, token: str, scan_ids: list[int], logs: list[ClientLog]) -> dict[str, int]:
    """Lost updates: acknowledged saves missing from the chain or with other content; gaps."""
    import httpx
    from PIL import Image

    acked: dict[int, dict[int, str]] = defaultdict(dict)
    duplicate_acks = 0
    for log in logs:
        for sid, version, sha in log.saves:
            duplicate_acks += version in acked[sid]
            acked[sid][version] = sha
    lost = chain_breaks = checked = 0
    with httpx.Client(base_url=base, headers={"Authorization": f"Bearer {token}"}, timeout=60) as c:
        for sid in scan_ids:
            rows = []
            for offset in range(0, 10**6, 1000):
                page = c.get(
                    f"/api/v1/scans/{sid}/labels/versions", params={"limit": 1000, "offset": offset}
                ).json()
                rows += page
                if len(page) < 1000:
                    break
            versions = sorted(r["version"] for r in rows)
            chain_breaks += versions != list(range(1, len(versions) + 1))
            chain_breaks += sum(
                1 for r in rows if r["version"] > 1 and r["parent_version"] != r["version"] - 1
            )
            for version, sha in acked[sid].items():
                r = c.get(f"/api/v1/scans/{sid}/labels/versions/{version}/mask.png")
                checked += 1
                got = np.array(Image.open(io.BytesIO(r.content))) if r.status_code == 200 else None
                lost += got is None or mask_sha(got) != sha
            lost += len(versions) - len(acked[sid])  # a version nobody was told about
    return {
        "lost_updates": lost + duplicate_acks,
        "chain_breaks": chain_breaks,
        "saves_verified": checked,
    }
