"""``spherelabel bench upload``: a campaign of synthetic scans through ``spherelabel remote``'s
upload path against a real uvicorn on loopback.

1. Synthesise ``scans`` mangrove scans (PLY) and upload the folder with the client.
2. Upload it again: every file is found by its content and nothing is sent (goal: < 5 s).
3. Throughput, ``reps`` times interleaved, each into a fresh project: the anchor is ``curl -T``
   (streams the file, no hashing) file after file; then the client as users run it (hash, ask
   the server, stream). Both pay the same server (probe, blob store), so the ratio is the
   client's own overhead (goal ≥ 0.8×). Medians are reported.
"""

from __future__ import annotations

import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from statistics import median
from typing import Any

GOALS = {"second_run_s": 5.0, "throughput_vs_curl": 0.8}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextmanager
def _server(data: Path, secret: str, log: Path) -> Iterator[str]:
    """``uvicorn server.app:create_app`` (one process, SQLite in ``data``) on loopback; its URL."""
    from client.api import Client
    from client.errors import ClientError

    env = {**os.environ, "SPHERELABEL_DATA_DIR": str(data), "SPHERELABEL_SECRET_KEY": secret}
    env.pop("SPHERELABEL_DATABASE_URL", None)  # the default: SQLite in the data dir
    port = _free_port()
    argv = [sys.executable, "-m", "uvicorn", "server.app:create_app", "--factory",
            "--host", "127.0.0.1", "--port", str(port), "--log-level", "warning"]  # fmt: skip
    with log.open("ab") as out:
        proc = subprocess.Popen(argv, env=env, stdout=out, stderr=out, start_new_session=True)
    base = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 60
        with Client(base, "") as probe:
            while True:
                try:
                    probe.health()
                    break
                except ClientError:
                    if proc.poll() is not None or time.monotonic() > deadline:
                        raise RuntimeError(f"the server did not start (see {log})") from None
                    time.sleep(0.2)
        yield base
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def _synth(folder: Path, scans: int, step: float) -> list[Path]:
    from spherelabel.io import write_scan
    from spherelabel.synthetic import SynthParams, generate_scan

    params = SynthParams(step_v_deg=step, step_h_deg=step)
    return [
        write_scan(generate_scan("mangrove", seed, params), folder / f"mangrove_{seed:02d}.ply")
        for seed in range(scans)
    ]


def _curl(base: str, token: str, project_id: int, files: list[Path]) -> float:
    """Seconds for curl to upload ``files`` one after the other (each must answer 201)."""
    t0 = time.perf_counter()
    for path in files:
        url = f"{base}/api/v1/projects/{project_id}/scans?filename={path.name}"
        out = subprocess.run(
            ["curl", "-sS", "-o", "/dev/null", "-w", "%{http_code}", "-X", "POST", "-T", str(path),
             "-H", f"Authorization: Bearer {token}", "-H", "Content-Type: application/octet-stream",
             url],
            capture_output=True, text=True, check=True,
        )  # fmt: skip
        if out.stdout != "201":
            raise RuntimeError(f"curl upload of {path.name} answered {out.stdout}")
    return time.perf_counter() - t0


def _client_run(api: Any, project_id: int, files: list[Path]) -> tuple[float, list[Any]]:
    from client.uploads import upload_batch

    t0 = time.perf_counter()
    done = upload_batch(api, project_id, files)
    return time.perf_counter() - t0, done


def run_upload_benchmark(*, scans: int, step: float, reps: int, json_path: str | None) -> int:
    from client.api import Client

    from .report import markdown_table, write_results

    work = Path(tempfile.mkdtemp(prefix="sl-bench-upload-"))
    try:
        folder = work / "campaign"
        folder.mkdir()
        print(f"bench upload: synthesising {scans} scans at {step:g}° …", file=sys.stderr)
        files = _synth(folder, scans, step)
        sizes = [p.stat().st_size for p in files]
        total = sum(sizes)
        secret = secrets.token_urlsafe(24)
        data = work / "data"
        with _server(data, secret, work / "server.log") as base:
            token = _curator_token(data, secret)
            with Client(base, token) as api:
                first_project = api.create_project({"name": "campaign"}).id
                first_s, first = _client_run(api, first_project, files)
                second_s, second = _client_run(api, first_project, files)
                curl_s, client_s = [], []
                for rep in range(reps):
                    pid = api.create_project({"name": f"curl-{rep}"}).id
                    curl_s.append(_curl(base, token, pid, files))
                    pid = api.create_project({"name": f"client-{rep}"}).id
                    client_s.append(_client_run(api, pid, files)[0])
    finally:
        shutil.rmtree(work, ignore_errors=True)
    mb = total / 1e6
    curl_mbs, client_mbs = mb / median(curl_s), mb / median(client_s)
    results: dict[str, Any] = {
        "scans": scans, "step_deg": step, "bytes": total, "file_bytes": sizes, "reps": reps,
        "first_run_s": first_s, "second_run_s": second_s,
        "first_statuses": [d.status for d in first], "second_statuses": [d.status for d in second],
        "curl_s": curl_s, "client_s": client_s, "curl_mb_s": curl_mbs, "client_mb_s": client_mbs,
        "ratio": client_mbs / curl_mbs, "load": os.getloadavg(), "goals": GOALS,
    }  # fmt: skip
    table = markdown_table(
        ["run", "files", "MB", "median s", "MB/s", "vs curl"],
        [
            ["client, first upload", scans, mb, first_s, mb / first_s, ""],
            ["client, second run (all skipped)", scans, 0.0, second_s, "", ""],
            [f"anchor: curl -T ({reps} runs)", scans, mb, median(curl_s), curl_mbs, "1×"],
            [f"client ({reps} runs)", scans, mb, median(client_s), client_mbs,
             f"{client_mbs / curl_mbs:.2f}×"],
        ],
    )  # fmt: skip
    skipped = sum(d.status == "skipped" for d in second)
    load = ", ".join(f"{v:.1f}" for v in results["load"])
    notes = (
        f"`spherelabel bench upload --scans {scans} --step {step:g} --reps {reps}`: {scans} "
        f"synthetic mangrove scans at {step:g}° as binary PLY ({min(sizes) / 1e6:.1f}–"
        f"{max(sizes) / 1e6:.1f} MB, {mb:.0f} MB in all) uploaded to uvicorn (1 process, SQLite) "
        "on loopback, file after file. The client hashes each file, asks the server by content "
        "and streams it 1 MiB at a time; the anchor is `curl -X POST -T FILE` of the same files "
        "into a fresh project, interleaved with the client's runs. Load average at the end: "
        f"{load}.\n\n- second run: {skipped} of {scans} skipped, nothing sent, "
        f"{second_s:.2f} s (goal < {GOALS['second_run_s']:g} s); throughput "
        f"{client_mbs:.0f} MB/s vs curl {curl_mbs:.0f} MB/s = {client_mbs / curl_mbs:.2f}× "
        f"(goal ≥ {GOALS['throughput_vs_curl']:g}×)."
    )
    write_results("upload", results, table, json_path=json_path, notes=notes)
    print(table)
    ok = all(s == "uploaded" for s in results["first_statuses"]) and all(
        s == "skipped" for s in results["second_statuses"]
    )
    return 0 if ok else 1


def _curator_token(data: Path, secret: str) -> str:
    """A curator and its API token, made in the server's database (the server made the schema)."""
    from server.db import Role
    from server.db.session import Database
    from server.services import users as users_service
    from server.settings import Settings

    settings = Settings(_env_file=None, data_dir=data, secret_key=secret)
    db = Database.from_settings(settings)
    try:
        with db.session_factory() as session:
            user = users_service.create_user(
                session, name="bench", role=Role.curator, password=None
            )
            token, _ = users_service.create_api_token(
                session, settings, user=user, name="bench", expires_days=None
            )
    finally:
        db.dispose()
    return token
