"""The load of ``spherelabel bench api``: simulated annotators (a ``client.Client`` per process)
and the verification of every scan's label-version chain afterwards."""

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

from .api_data import GRID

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
    """``fn``'s result, or the client's error (a 409 is the caller's to count; any other error
    is logged and the run goes on)."""
    from client import ClientError, VersionConflict

    t0 = time.perf_counter()
    try:
        r = fn(*args, **kwargs)
    except ClientError as exc:  # an error answer (its status) or none (599)
        log.records.append(Record(route, (time.perf_counter() - t0) * 1000, exc.status or 599))
        if not isinstance(exc, VersionConflict):
            log.errors.append(f"{route}: {type(exc).__name__}: {exc}"[:300])
        return exc
    log.records.append(Record(route, (time.perf_counter() - t0) * 1000, 200))
    return r


def _save_once(client: Any, log: ClientLog, rng: random.Random, scan_id: int) -> None:
    from client import LabelMask, SavedLabels, VersionConflict

    for _ in range(5):  # on 409: reload, re-apply the stroke, save again
        got = _timed(log, "label_get", client.labels, scan_id)
        if not isinstance(got, LabelMask):
            return
        mask = got.mask.copy()
        r0, c0 = rng.randrange(0, GRID[0] - 40), rng.randrange(0, GRID[1] - 80)
        mask[r0 : r0 + rng.randrange(5, 40), c0 : c0 + rng.randrange(5, 80)] = rng.randrange(1, 6)
        # strict: the chain check compares each version with the mask sent (a merged save stores
        # more than that; ``bench collab`` measures merging)
        put = _timed(log, "label_save", client.save_labels, scan_id, mask, base=got,
                     tool="brush", active_seconds=1.5, merge=False)  # fmt: skip
        if isinstance(put, SavedLabels):
            log.saves.append((scan_id, put.version.version, mask_sha(mask)))
            return
        if not isinstance(put, VersionConflict):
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
    from client import NO_RETRY, Client

    log = ClientLog()
    rng = random.Random(seed)
    scan_ids = ctx["scan_ids"]
    with Client(base, token, policy=NO_RETRY, timeout=30) as c:  # a retry would hide an error
        for sid in scan_ids:  # warm-up (untimed): every layer once, as a browser would
            for name in LAYERS:
                c.layer(sid, f"{name}.png")
        deadline = _warm_then_wait(ready, rng, think_s) + seconds
        while time.perf_counter() < deadline:
            sid = rng.choice(scan_ids)
            pick = rng.random()
            if pick < 0.6:
                _timed(log, "layer_png", c.layer, sid, f"{rng.choice(LAYERS)}.png")
            elif pick < 0.8:
                _save_once(c, log, rng, sid)
            else:
                _timed(log, "review_queue", c.review, ctx["project_id"], status="open", limit=50)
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
    from PIL import Image

    from client import Client, NotFound

    acked: dict[int, dict[int, str]] = defaultdict(dict)
    duplicate_acks = 0
    for log in logs:
        for sid, version, sha in log.saves:
            duplicate_acks += version in acked[sid]
            acked[sid][version] = sha
    lost = chain_breaks = checked = 0
    with Client(base, token, timeout=60) as c:
        for sid in scan_ids:
            rows = c.label_versions(sid)
            versions = sorted(r.version for r in rows)
            chain_breaks += versions != list(range(1, len(versions) + 1))
            chain_breaks += sum(
                1 for r in rows if r.version > 1 and r.parent_version != r.version - 1
            )
            for version, sha in acked[sid].items():
                checked += 1
                try:
                    png = c.request("GET", f"/scans/{sid}/labels/versions/{version}/mask.png")
                except NotFound:
                    lost += 1
                    continue
                lost += mask_sha(np.array(Image.open(io.BytesIO(png.content)))) != sha
            lost += len(versions) - len(acked[sid])  # a version nobody was told about
    return {
        "lost_updates": lost + duplicate_acks,
        "chain_breaks": chain_breaks,
        "saves_verified": checked,
    }
