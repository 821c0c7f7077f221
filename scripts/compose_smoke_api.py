"""The API half of scripts/compose-smoke.sh: drive a running compose stack through its ports.

Logs in, creates a project, uploads labelled synthetic scans (their ground truth becomes label
version 1), waits for the ingests, starts a two-member train job, kills the container of the
worker that trains a member once both workers train one, and checks that the member is taken
over by the other worker and that the training registers and promotes a model version; then
predicts a scan with it and reads the prediction as a layer. Prints one JSON object (timings,
workers seen) on stdout; exits 1 with the reason on stderr when a step fails. Standard library
only (runs with any python3).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
import urllib.error
import urllib.parse
import urllib.request
from collections.abc import Callable
from pathlib import Path
from typing import Any

PNG = b"\x89PNG\r\n\x1a\n"


class SmokeError(Exception):
    """A step of the smoke run that did not do what it should."""


class Api:
    def __init__(self, base: str) -> None:
        self.base = base.rstrip("/") + "/api/v1"
        self.token = ""

    def call(
        self, method: str, path: str, body: bytes | None = None, content_type: str = ""
    ) -> tuple[int, bytes]:
        req = urllib.request.Request(self.base + path, data=body, method=method)
        if self.token:
            req.add_header("Authorization", f"Bearer {self.token}")
        if content_type:
            req.add_header("Content-Type", content_type)
        try:
            with urllib.request.urlopen(req, timeout=120) as resp:
                return resp.status, resp.read()
        except urllib.error.HTTPError as err:
            return err.code, err.read()

    def json(self, method: str, path: str, payload: Any = None) -> Any:
        body = None if payload is None else json.dumps(payload).encode()
        status, data = self.call(method, path, body, "application/json" if body else "")
        if status >= 300:
            raise SmokeError(f"{method} {path}: {status} {data[:300]!r}")
        return json.loads(data)


def wait_for(what: str, check: Callable[[], Any], timeout_s: float, poll_s: float = 1.0) -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if value := check():
            return value
        time.sleep(poll_s)
    raise SmokeError(f"timed out after {timeout_s:.0f} s waiting for {what}")


def container_of(podman: list[str], containers: list[str], worker: str) -> str:
    """The container whose hostname is the host part of a job's ``worker`` (host:pid)."""
    host = worker.rsplit(":", 1)[0]
    for name in containers:
        out = subprocess.run(
            [*podman, "inspect", "--format", "{{.Config.Hostname}}", name],
            capture_output=True,
            text=True,
            check=True,
        )
        if out.stdout.strip() == host:
            return name
    raise SmokeError(f"no container of {containers} has the hostname {host!r}")


def run(args: argparse.Namespace) -> dict[str, Any]:
    api = Api(args.server)
    podman = args.podman.split()
    status, body = api.call(
        "POST",
        "/auth/login",
        urllib.parse.urlencode({"username": args.user, "password": args.password}).encode(),
        "application/x-www-form-urlencoded",
    )
    if status != 200:
        raise SmokeError(f"login: {status} {body[:200]!r}")
    api.token = json.loads(body)["access_token"]

    # a coarse grid keeps ingest and training to seconds on a CPU
    project = api.json(
        "POST",
        "/projects",
        {
            "name": args.project,
            "schema_name": "mangrove3d",
            "grid": {"step_v_deg": 1.0, "step_h_deg": 1.0},
            "features": {"radius": 0.5, "max_neighbors": 20},
            "stacks": ["IRZ", "N3", "CAP"],
        },
    )
    t0 = time.monotonic()
    scans = []
    for path in sorted(Path(args.scans).glob("*.ply")):
        status, body = api.call(
            "POST",
            f"/projects/{project['id']}/scans?filename={path.name}&name={path.stem}",
            path.read_bytes(),
            "application/octet-stream",
        )
        if status not in (200, 201):
            raise SmokeError(f"upload {path.name}: {status} {body[:300]!r}")
        scans += json.loads(body)
    if len(scans) < 3:
        raise SmokeError(f"{len(scans)} scans uploaded, 3 wanted")

    def ingested() -> bool:
        rows = api.json("GET", f"/projects/{project['id']}/scans")
        failed = [s["name"] for s in rows if s["status"] == "failed"]
        if failed:
            raise SmokeError(f"ingest failed: {failed}")
        return all(s["status"] == "ready" for s in rows)

    wait_for("the ingests", ingested, args.timeout_s)
    ingest_s = time.monotonic() - t0
    ingest_workers = {j["worker"] for j in api.json("GET", "/jobs?type=ingest") if j["worker"]}

    t0 = time.monotonic()
    options = {"member_names": ["unet_tiny", "unet_tiny"], "stack": "IRZ", "n_tiles": 3}
    options |= {"buffer": 16, "batch_size": 3, "patience": args.epochs}
    payload = {"project_id": project["id"], "epochs": args.epochs, "options": options}
    train = api.json("POST", "/jobs", {"type": "train", "payload": payload})

    def members_on_two_workers() -> list[dict[str, Any]] | None:
        members = api.json("GET", f"/jobs?parent_id={train['id']}")
        running = [m for m in members if m["status"] == "running" and m["progress"] > 0]
        if len(running) == 2 and running[0]["worker"] != running[1]["worker"]:
            return members
        for m in members:
            if m["status"] in ("failed", "cancelled"):
                raise SmokeError(f"member job {m['id']} {m['status']}: {m['message']}")
        return None

    members = wait_for("both members training on two workers", members_on_two_workers, 300)
    victim = members[0]
    victim_container = container_of(podman, args.workers, victim["worker"])
    subprocess.run([*podman, "kill", victim_container], capture_output=True, check=True)
    killed_at = time.monotonic()

    def finished() -> dict[str, Any] | None:
        job = api.json("GET", f"/jobs/{train['id']}")
        return job if job["status"] in ("succeeded", "failed", "cancelled") else None

    job = wait_for("the train job to finish", finished, args.timeout_s, 2.0)
    if job["status"] != "succeeded":
        raise SmokeError(f"train job {job['status']}: {job['message']}")
    taken = api.json("GET", f"/jobs/{victim['id']}")
    if taken["status"] != "succeeded" or taken["attempts"] < 2:
        raise SmokeError(f"killed member: {taken['status']}, attempts {taken['attempts']}")
    if taken["worker"] == victim["worker"]:
        raise SmokeError("the killed member finished on the worker that was killed")
    train_s = time.monotonic() - t0
    takeover_s = time.monotonic() - killed_at

    if not job["result"].get("promoted"):
        raise SmokeError(f"the new model version is not active: {job['result'].get('decision')}")
    # the promotion re-predicts only scans not fully labelled, and these carry their ground truth
    payload = {"project_id": project["id"], "scan_ids": [scans[0]["id"]]}
    predict = api.json("POST", "/jobs", {"type": "predict", "payload": payload})

    def predicted() -> dict[str, Any] | None:
        job = api.json("GET", f"/jobs/{predict['id']}")
        return job if job["status"] in ("succeeded", "failed", "cancelled") else None

    job = wait_for("the prediction", predicted, args.timeout_s, 2.0)
    if job["status"] != "succeeded":
        raise SmokeError(f"predict job {job['status']}: {job['message']}")
    status, png = api.call("GET", f"/scans/{scans[0]['id']}/layers/pseudo_label.png")
    if status != 200 or not png.startswith(PNG):
        raise SmokeError(f"pseudo_label.png: {status} {png[:40]!r}")
    return {
        "project": args.project,
        "scans": len(scans),
        "ingest_s": round(ingest_s, 1),
        "ingest_workers": len(ingest_workers),
        "train_s": round(train_s, 1),
        "takeover_s": round(takeover_s, 1),
        "killed": victim_container,
        "member_attempts": taken["attempts"],
        "pseudo_label_png_bytes": len(png),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--server", required=True, help="the server's URL, e.g. http://127.0.0.1:18000")
    p.add_argument("--user", required=True)
    p.add_argument("--password", required=True)
    p.add_argument("--project", required=True, help="name of the project to create")
    p.add_argument("--scans", required=True, help="folder of labelled synthetic PLY scans")
    p.add_argument("--workers", required=True, nargs=2, help="the two worker containers")
    p.add_argument("--podman", default="podman", help="podman command line (with global flags)")
    p.add_argument("--epochs", type=int, default=12)
    p.add_argument("--timeout-s", type=float, default=600)
    args = p.parse_args()
    try:
        print(json.dumps(run(args)))
    except (SmokeError, subprocess.CalledProcessError, OSError) as err:
        print(f"compose-smoke: {err}", file=sys.stderr)
        sys.exit(1)


if __name__ == "__main__":
    main()
