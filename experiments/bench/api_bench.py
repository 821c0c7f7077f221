"""``spherelabel bench api``: simulated annotators against a real uvicorn process on loopback.

Per database (SQLite file, PostgreSQL scratch database): prepare a project with ``scans`` ready
scans at the paper's 540 × 1440 grid (synthetic feature cubes, previews, a prediction and a review
queue — ingest itself is not measured), start ``uvicorn server.app:create_app`` as a subprocess,
then let ``users`` clients (``client.Client``, no retries), each in its own process with its
own API token, fetch layer PNGs, save masks (GET current → paint a rectangle → PUT with
If-Match, retrying on 409) and list the review queue for ``seconds``. At the end the version
chain of every scan is verified: versions 1..N without gaps, each the child of the previous one,
and every acknowledged save present with the exact mask that was sent. Anchor (same run): the
same PNG files served by Starlette's StaticFiles under uvicorn with no database and no auth, to
the same kind of clients.
"""

from __future__ import annotations

import os
import secrets
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from .api_data import copy_previews, prepare
from .api_load import ClientLog, Record, run_clients, verify

GOALS = {"layer_png_p95_ms": 30.0, "label_save_p95_ms": 100.0}


def scratch_database(pg_url: str) -> tuple[str, Callable[[], None]]:
    """A fresh database on the PostgreSQL server at ``pg_url``: its URL and the call that drops
    it (connections and all)."""
    import psycopg
    from sqlalchemy.engine import make_url

    admin = make_url(pg_url)
    name = f"sl_bench_{secrets.token_hex(4)}"
    plain = admin.set(drivername="postgresql").render_as_string(hide_password=False)
    with psycopg.connect(plain, autocommit=True) as conn:
        conn.execute(f'CREATE DATABASE "{name}"')

    def drop() -> None:
        with psycopg.connect(plain, autocommit=True) as conn:
            conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')

    return admin.set(database=name).render_as_string(hide_password=False), drop


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _wait_http(url: str, proc: subprocess.Popen[bytes], timeout: float = 60.0) -> None:
    import httpx

    t0 = time.time()
    while time.time() - t0 < timeout:
        if proc.poll() is not None:
            raise RuntimeError(f"server exited with {proc.returncode}")
        try:
            if httpx.get(url, timeout=1).status_code < 500:
                return
        except httpx.HTTPError:
            pass
        time.sleep(0.2)
    raise RuntimeError(f"server did not answer {url}")


def _stop(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def _start(argv: list[str], env: dict[str, str], log_path: Path) -> subprocess.Popen[bytes]:
    with open(log_path, "ab") as log:
        return subprocess.Popen(argv, env=env, stdout=log, stderr=log, start_new_session=True)


def _anchor(folder: Path, seconds: float, users: int, think_ms: float) -> list[float]:
    """Latencies (ms) of the same PNGs from a bare Starlette StaticFiles app under uvicorn."""
    port = _free_port()
    code = (
        "import sys, uvicorn; from starlette.applications import Starlette; "
        "from starlette.routing import Mount; from starlette.staticfiles import StaticFiles; "
        "uvicorn.run(Starlette(routes=[Mount('/', StaticFiles(directory=sys.argv[1]))]), "
        "host='127.0.0.1', port=int(sys.argv[2]), log_level='warning')"
    )
    proc = _start([sys.executable, "-c", code, str(folder), str(port)], dict(os.environ),
                  folder.parent / "anchor.log")  # fmt: skip
    files = sorted(p.name for p in folder.iterdir())
    try:
        _wait_http(f"http://127.0.0.1:{port}/{files[0]}", proc)
        jobs = [
            {"base": f"http://127.0.0.1:{port}", "files": files, "seconds": seconds,
             "think_s": think_ms / 1000, "seed": i}
            for i in range(users)
        ]  # fmt: skip
        logs, _ = run_clients("static", jobs)
    finally:
        _stop(proc)
    errors = [e for log in logs for e in log.errors]
    if errors:
        raise RuntimeError(f"anchor clients failed: {errors[0]}")
    times = [r.ms for log in logs for r in log.records if r.status == 200]
    return times


def _one_database(
    kind: str,
    *,
    seconds: float,
    users: int,
    scans: int,
    think_ms: float,
    pg_url: str,
    server_workers: int,
) -> dict[str, Any]:
    from server.settings import Settings

    work = Path(tempfile.mkdtemp(prefix=f"sl-bench-{kind}-"))
    url, drop = scratch_database(pg_url) if kind == "postgresql" else ("", None)
    try:
        secret = secrets.token_urlsafe(24)
        settings = Settings(
            _env_file=None,
            data_dir=work / "data",
            database_url=url,
            secret_key=secret,
        )
        ctx = prepare(settings, users=users, scans=scans)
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
            _wait_http(f"{base}/api/v1/health", proc)
            jobs = [
                {"base": base, "token": token, "ctx": ctx, "seconds": seconds,
                 "think_s": think_ms / 1000, "seed": i}
                for i, token in enumerate(ctx["tokens"])
            ]  # fmt: skip
            logs, elapsed = run_clients("annotator", jobs)
            check = verify(base, ctx["tokens"][0], ctx["scan_ids"], logs)
        finally:
            _stop(proc)
        previews = work / "previews"
        previews.mkdir()
        copy_previews(settings, ctx["scan_ids"][0], previews)
        anchor = _anchor(previews, min(seconds, 20.0), users, think_ms)
    finally:
        if drop is not None:
            drop()
    return _summarise(kind, logs, elapsed, check, anchor)


def _pct(values: list[float]) -> tuple[float, float, float]:
    if not values:
        return float("nan"), float("nan"), float("nan")
    p50, p95, p99 = np.percentile(values, [50, 95, 99])
    return float(p50), float(p95), float(p99)


def _summarise(
    kind: str, logs: list[ClientLog], elapsed: float, check: dict[str, int], anchor: list[float]
) -> dict[str, Any]:
    by_route: dict[str, list[Record]] = defaultdict(list)
    for log in logs:
        for rec in log.records:
            by_route[rec.route].append(rec)
    routes = {}
    for route, recs in sorted(by_route.items()):
        ok = [r.ms for r in recs if r.status < 400 or (route == "label_save" and r.status == 409)]
        p50, p95, p99 = _pct(ok)
        errors = sum(
            1 for r in recs if r.status >= 400 and not (route == "label_save" and r.status == 409)
        )
        routes[route] = {
            "n": len(recs),
            "p50_ms": p50,
            "p95_ms": p95,
            "p99_ms": p99,
            "errors": errors,
        }
    a50, a95, a99 = _pct(anchor)
    return {
        "database": kind,
        "seconds": elapsed,
        "requests": sum(r["n"] for r in routes.values()),
        "routes": routes,
        "saves": sum(len(log.saves) for log in logs),
        "conflicts_409": sum(log.conflicts for log in logs),
        "errors": sum(len(log.errors) for log in logs),
        "error_samples": [e for log in logs for e in log.errors][:10],
        "anchor_static_png": {"n": len(anchor), "p50_ms": a50, "p95_ms": a95, "p99_ms": a99},
        **check,
    }


def run_api_benchmark(
    *,
    seconds: float,
    users: int,
    scans: int,
    think_ms: float,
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
    runs = []
    for kind in databases:
        print(f"bench api: {kind}, {users} users, {seconds:g} s …", file=sys.stderr)
        runs.append(
            _one_database(
                kind,
                seconds=seconds,
                users=users,
                scans=scans,
                think_ms=think_ms,
                pg_url=pg_url,
                server_workers=server_workers,
            )
        )
    rows = []
    for run in runs:
        anchor_p95 = run["anchor_static_png"]["p95_ms"]
        for route, s in run["routes"].items():
            ratio = s["p95_ms"] / anchor_p95 if route == "layer_png" and anchor_p95 else ""
            rows.append([run["database"], route, s["n"], s["p50_ms"], s["p95_ms"], s["p99_ms"],
                         s["errors"], f"{ratio:.2g}×" if ratio else ""])  # fmt: skip
        a = run["anchor_static_png"]
        rows.append([run["database"], "anchor: StaticFiles PNG", a["n"], a["p50_ms"], a["p95_ms"],
                     a["p99_ms"], 0, "1×"])  # fmt: skip
    table = markdown_table(
        ["database", "route", "requests", "p50 ms", "p95 ms", "p99 ms", "errors", "p95 / anchor"],
        rows,
    )
    verdicts = []
    for run in runs:
        layer = run["routes"].get("layer_png", {}).get("p95_ms", float("nan"))
        save = run["routes"].get("label_save", {}).get("p95_ms", float("nan"))
        verdicts.append(
            f"{run['database']}: {run['requests']} requests in {run['seconds']:.0f} s, "
            f"{run['saves']} saves ({run['conflicts_409']} answered 409 and retried), "
            f"errors {run['errors']}, lost updates {run['lost_updates']}, chain breaks "
            f"{run['chain_breaks']} ({run['saves_verified']} saves verified); layer PNG p95 "
            f"{layer:.1f} ms (goal ≤ {GOALS['layer_png_p95_ms']:g}), label save p95 {save:.1f} ms "
            f"(goal ≤ {GOALS['label_save_p95_ms']:g})."
        )
    how = [
        f"`spherelabel bench api --seconds {seconds:g} --users {users} --think-ms {think_ms:g}`:",
        f"{users} simulated",
        f"annotators (an httpx client per process, {think_ms:g} ms think time ±50 %) against",
        f"uvicorn ({server_workers} worker processes) on loopback, {scans} shared scans of",
        "540 × 1440 pixels. Actions: 60 % layer PNG, 20 % mask save (GET + PUT of a",
        "540 × 1440 PNG with If-Match; 409 → reload and retry), 20 % review queue page.",
        "Latencies are client-side wall times; 409s of saves are expected under contention",
        "and are not errors. Anchor: the same PNG files from a bare Starlette StaticFiles app",
        "under uvicorn (no auth, no database), same clients.",
    ]
    notes = " ".join(how) + "\n\n" + "\n".join(f"- {v}" for v in verdicts)
    write_results("api", {"runs": runs, "goals": GOALS}, table, json_path=json_path, notes=notes)
    print(table)
    failed = any(r["errors"] or r["lost_updates"] or r["chain_breaks"] for r in runs)
    return 1 if failed else 0
