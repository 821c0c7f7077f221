"""``spherelabel bench collab``: annotators painting disjoint blocks of ONE scan at once.

Per database (SQLite file, PostgreSQL scratch database): one ready 540 × 1440 scan, ``users``
annotators (an httpx client per process, own API token), each owning one block of the grid. An
annotator paints a rectangle of a random class inside its block, saves it as a compact patch
(``PATCH …/labels``, If-Match = the version its last save got), waits its think time, and every
``refresh_every`` strokes reloads the whole mask as the browser would to show the others' work. A
409 is a save refused (the client reloads; the stroke is not retried). The server merges every
stale-base save onto the head. Afterwards every acknowledged save is replayed onto the initial
mask in version order and each version's stored mask is compared with the replay: a version
differing from it, missing, or acknowledged twice is a lost update. Anchor (same run): the same
clients, requests and bodies against a bare Starlette app under uvicorn that parses the multipart
body and answers (no auth, no database, no merge).
"""

from __future__ import annotations

import io
import math
import os
import random
import secrets
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from .api_bench import _free_port, _pct, _start, _stop, _wait_http, scratch_database
from .api_data import GRID, png_bytes, prepare
from .api_load import ClientLog, _timed, _warm_then_wait, run_clients

GOALS = {"accepted_first_try": 0.99, "label_save_p95_ms": 100.0, "lost_updates": 0}


def blocks(users: int, shape: tuple[int, int] = GRID) -> list[tuple[int, int, int, int]]:
    """``users`` disjoint (row0, col0, row1, col1) blocks tiling the grid, one per annotator."""
    cols = math.ceil(math.sqrt(users * shape[1] / shape[0]))
    rows = math.ceil(users / cols)
    bh, bw = shape[0] // rows, shape[1] // cols
    return [(r * bh, c * bw, (r + 1) * bh, (c + 1) * bw) for r in range(rows) for c in range(cols)][
        :users
    ]


def _read_mask(content: bytes) -> np.ndarray:
    from PIL import Image

    return np.array(Image.open(io.BytesIO(content)))


def painter(
    base: str,
    token: str,
    scan_id: int,
    block: tuple[int, int, int, int],
    seconds: float,
    think_s: float,
    refresh_every: int,
    seed: int,
    ready: Any,
) -> ClientLog:
    """One annotator: strokes inside ``block`` saved as patches; returns its timed requests and
    its acknowledged strokes (version, row0, col0, patch)."""
    import httpx

    log = ClientLog()
    rng = random.Random(seed)
    url = f"/api/v1/scans/{scan_id}/labels"
    b0, c0, b1, c1 = block
    with httpx.Client(base_url=base, headers={"Authorization": f"Bearer {token}"}, timeout=30) as c:
        got = c.get(url)  # warm-up (untimed): the mask and version this annotator starts from
        local = _read_mask(got.content)[b0:b1, c0:c1].copy()
        version = int(got.headers.get("x-label-version", "0"))
        deadline = _warm_then_wait(ready, rng, think_s) + seconds
        n = 0
        while time.perf_counter() < deadline:
            h, w = rng.randrange(3, 20), rng.randrange(3, 40)
            r, k = rng.randrange(0, b1 - b0 - h), rng.randrange(0, c1 - c0 - w)
            local[r : r + h, k : k + w] = rng.randrange(1, 6)
            patch = local[r : r + h, k : k + w].copy()
            put = _timed(
                log,
                "label_save",
                c.patch,
                url,
                files={"patch": ("patch.png", png_bytes(patch), "image/png")},
                data={"row0": str(b0 + r), "col0": str(c0 + k), "tool": "brush"},
                headers={"If-Match": str(version)},
            )
            if put is not None and put.status_code == 200:
                version = int(put.json()["version"])
                log.strokes.append((version, b0 + r, c0 + k, patch))
            elif put is not None and put.status_code == 409:
                log.conflicts += 1  # refused: reload, drop the stroke
                again = c.get(url)
                local = _read_mask(again.content)[b0:b1, c0:c1].copy()
                version = int(again.headers.get("x-label-version", "0"))
            elif put is not None:
                log.errors.append(f"label_save {put.status_code}: {put.text[:200]}")
            n += 1
            if n % refresh_every == 0:
                _timed(log, "label_get", c.get, url)
            time.sleep(think_s * rng.uniform(0.5, 1.5))
    return log


def replay(
    base: str, token: str, scan_id: int, initial: np.ndarray, logs: list[ClientLog]
) -> dict[str, int]:
    """Replay every acknowledged stroke in version order; compare each stored version with it.

    ``initial``: (H, W) uint8 mask of version 0. Lost updates: versions whose stored mask differs
    from the replay, acknowledged versions that do not exist, versions acknowledged twice or to
    no one.
    """
    import httpx

    acked: dict[int, tuple[int, int, np.ndarray]] = {}
    twice = 0
    for log in logs:
        for version, row0, col0, patch in log.strokes:
            twice += version in acked
            acked[version] = (row0, col0, patch)
    expected = initial.copy()
    lost = chain_breaks = checked = 0
    with httpx.Client(base_url=base, headers={"Authorization": f"Bearer {token}"}, timeout=60) as c:
        url = f"/api/v1/scans/{scan_id}/labels"
        head = int(c.get(url).headers["x-label-version"])
        rows: list[dict[str, Any]] = []
        for offset in range(0, head + 1, 1000):
            rows += c.get(f"{url}/versions", params={"limit": 1000, "offset": offset}).json()
        parents = {r["version"]: r["parent_version"] for r in rows}
        chain_breaks += sorted(parents) != list(range(1, head + 1))
        chain_breaks += sum(1 for v, p in parents.items() if v > 1 and p != v - 1)
        for version in range(1, head + 1):
            if version not in acked:
                lost += 1  # a version nobody was told about
                continue
            row0, col0, patch = acked[version]
            expected[row0 : row0 + patch.shape[0], col0 : col0 + patch.shape[1]] = patch
            got = c.get(f"{url}/versions/{version}/mask.png")
            checked += 1
            lost += got.status_code != 200 or not np.array_equal(_read_mask(got.content), expected)
    lost += twice + sum(1 for v in acked if v > head)
    return {"lost_updates": lost, "chain_breaks": chain_breaks, "versions_replayed": checked}


def anchor_app(mask_png: str) -> Any:
    """The anchor: a bare Starlette app taking the same requests (multipart parsed, no auth, no
    database); GET answers with the given PNG file."""
    from starlette.applications import Starlette
    from starlette.requests import Request
    from starlette.responses import JSONResponse, Response
    from starlette.routing import Route

    body = Path(mask_png).read_bytes()
    count = iter(range(1, 10**9))

    async def labels(request: Request) -> Response:
        if request.method == "GET":
            return Response(body, media_type="image/png", headers={"X-Label-Version": "0"})
        form = await request.form()
        upload = form["patch"]
        await upload.read()  # type: ignore[union-attr]
        return JSONResponse({"version": next(count), "merged": False})

    return Starlette(routes=[Route("/api/v1/scans/{sid}/labels", labels, methods=["GET", "PATCH"])])


def _stats(logs: list[ClientLog], route: str) -> dict[str, Any]:
    recs = [r for log in logs for r in log.records if r.route == route]
    p50, p95, p99 = _pct([r.ms for r in recs])
    return {
        "n": len(recs),
        "ok": sum(r.status == 200 for r in recs),
        "p50_ms": p50,
        "p95_ms": p95,
        "p99_ms": p99,
    }


def _jobs(base: str, tokens: list[str], scan_id: int, opts: dict[str, Any]) -> list[dict[str, Any]]:
    return [
        {"base": base, "token": token, "scan_id": scan_id, "block": block, "seed": i, **opts}
        for i, (token, block) in enumerate(zip(tokens, blocks(len(tokens)), strict=True))
    ]


def _anchor(work: Path, mask_png: bytes, scan_id: int, opts: dict[str, Any], users: int) -> Any:
    (work / "anchor-mask.png").write_bytes(mask_png)
    port = _free_port()
    code = (
        "import sys, uvicorn; from experiments.bench.collab_bench import anchor_app; "
        "uvicorn.run(anchor_app(sys.argv[1]), host='127.0.0.1', port=int(sys.argv[2]), "
        "log_level='warning')"
    )
    argv = [sys.executable, "-c", code, str(work / "anchor-mask.png"), str(port)]
    proc = _start(argv, dict(os.environ), work / "anchor.log")
    try:
        base = f"http://127.0.0.1:{port}"
        _wait_http(f"{base}/api/v1/scans/{scan_id}/labels", proc)
        logs, _ = run_clients(painter, _jobs(base, ["anchor"] * users, scan_id, opts))
    finally:
        _stop(proc)
    return _stats(logs, "label_save")


def one_database(
    kind: str, *, users: int, opts: dict[str, Any], pg_url: str, server_workers: int
) -> dict[str, Any]:
    """Prepare, serve, load, replay and measure the anchor for one database."""
    from server.settings import Settings

    work = Path(tempfile.mkdtemp(prefix=f"sl-bench-collab-{kind}-"))
    url, drop = scratch_database(pg_url) if kind == "postgresql" else ("", None)
    try:
        secret = secrets.token_urlsafe(24)
        settings = Settings(
            _env_file=None, data_dir=work / "data", database_url=url, secret_key=secret
        )
        ctx = prepare(settings, users=users, scans=1)
        scan_id = int(ctx["scan_ids"][0])
        port = _free_port()
        env = {
            **os.environ,
            "SPHERELABEL_DATA_DIR": str(settings.data_dir),
            "SPHERELABEL_DATABASE_URL": settings.sqlalchemy_url,
            "SPHERELABEL_SECRET_KEY": secret,
        }
        argv = [sys.executable, "-m", "uvicorn", "server.app:create_app", "--factory",
                "--host", "127.0.0.1", "--port", str(port), "--log-level", "warning",
                "--workers", str(server_workers)]  # fmt: skip
        proc = _start(argv, env, work / "server.log")
        base = f"http://127.0.0.1:{port}"
        try:
            import httpx

            _wait_http(f"{base}/api/v1/health", proc)
            auth = {"Authorization": f"Bearer {ctx['tokens'][0]}"}
            first = httpx.get(f"{base}/api/v1/scans/{scan_id}/labels", headers=auth, timeout=30)
            logs, elapsed = run_clients(painter, _jobs(base, ctx["tokens"], scan_id, opts))
            check = replay(base, ctx["tokens"][0], scan_id, _read_mask(first.content), logs)
        finally:
            _stop(proc)
        anchor = _anchor(work, first.content, scan_id, opts, users)
    finally:
        if drop is not None:
            drop()
    save = _stats(logs, "label_save")
    return {
        "database": kind,
        "seconds": elapsed,
        "label_save": save,
        "label_get": _stats(logs, "label_get"),
        "accepted_first_try": save["ok"] / max(save["n"], 1),
        "refused_409": sum(log.conflicts for log in logs),
        "errors": sum(len(log.errors) for log in logs),
        "error_samples": [e for log in logs for e in log.errors][:10],
        "anchor_save": anchor,
        **check,
    }


def run_collab_benchmark(
    *,
    seconds: float,
    users: int,
    think_ms: float,
    refresh_every: int,
    databases: list[str],
    pg_url: str,
    json_path: str | None,
    server_workers: int = 2,
) -> int:
    from spherelabel.errors import ConfigError

    from .report import markdown_table, write_results

    unknown = set(databases) - {"sqlite", "postgresql"}
    if unknown:
        raise ConfigError(f"unknown database(s) {sorted(unknown)}", hint="sqlite, postgresql")
    if not 1 <= users <= 200:
        raise ConfigError(f"--users {users}: give 1 to 200 annotators")
    opts = {"seconds": seconds, "think_s": think_ms / 1000, "refresh_every": refresh_every}
    load_before = os.getloadavg()
    runs = []
    for kind in databases:
        print(f"bench collab: {kind}, {users} annotators, {seconds:g} s …", file=sys.stderr)
        runs.append(
            one_database(kind, users=users, opts=opts, pg_url=pg_url, server_workers=server_workers)
        )
    rows = []
    for run in runs:
        s, a = run["label_save"], run["anchor_save"]
        ratio = s["p95_ms"] / a["p95_ms"] if a["p95_ms"] else float("nan")
        rows.append([run["database"], s["n"], f"{100 * run['accepted_first_try']:.2f} %",
                     s["p50_ms"], s["p95_ms"], s["p99_ms"], run["label_get"]["p95_ms"],
                     a["p50_ms"], a["p95_ms"], f"{ratio:.2g}×", run["lost_updates"],
                     run["versions_replayed"]])  # fmt: skip
    table = markdown_table(
        ["database", "saves", "accepted 1st try", "save p50 ms", "save p95 ms", "save p99 ms",
         "reload p95 ms", "anchor p50 ms", "anchor p95 ms", "p95 / anchor", "lost updates",
         "versions replayed"],
        rows,
    )  # fmt: skip
    load_after = os.getloadavg()
    notes = (
        f"`spherelabel bench collab --seconds {seconds:g} --users {users} --think-ms "
        f"{think_ms:g} --refresh-every {refresh_every}`: {users} annotators (an httpx client per "
        f"process, {think_ms:g} ms think time ±50 %) paint disjoint blocks of one 540 × 1440 scan "
        f"and save each stroke as a compact patch (If-Match = their last acknowledged version; "
        f"the server merges onto the head); a full reload every {refresh_every} strokes. uvicorn "
        f"with {server_workers} worker processes on loopback. Goals: ≥ 99 % of saves accepted "
        f"first try, save p95 ≤ 100 ms, 0 lost updates (every acknowledged save replayed, every "
        f"version compared). Anchor: the same clients and bodies against a bare Starlette app "
        f"that parses the multipart body (no auth, database or merge). Load average (1 min) "
        f"{load_before[0]:.2f} before, {load_after[0]:.2f} after."
    )
    write_results(
        "api-collab", {"runs": runs, "goals": GOALS}, table, json_path=json_path, notes=notes
    )
    print(table)
    failed = any(
        r["errors"] or r["lost_updates"] or r["chain_breaks"] or r["accepted_first_try"] < 0.99
        for r in runs
    )
    return 1 if failed else 0
