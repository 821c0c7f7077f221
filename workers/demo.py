"""``spherelabel demo``: the main job end to end on synthetic mangrove scans.

Each step writes into the demo folder and is skipped when its output already exists, so a second run
reuses everything and is up in seconds. Steps run in order: synthesise scans (ground truth
included), project them (features, maps, previews), then start the API server, a worker and the 3D
viewer, register the scans in a demo project (the worker ingests them) and print the URLs and the
login. Ctrl+C stops every process it started.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from spherelabel.progress import cli_bar

DEFAULT_SCANS = 12
DEMO_USER, DEMO_PASSWORD = "demo", "spherelabel-demo"


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "demo",
        help="run the main job on synthetic mangrove scans (reuses what exists)",
        description=__doc__.splitlines()[0],
    )
    p.add_argument("--dir", type=Path, default=Path("data/demo"), help="demo folder (data/demo)")
    p.add_argument("--scans", type=int, default=DEFAULT_SCANS, help="synthetic scans (12)")
    p.add_argument("--seed", type=int, default=0, help="first synthetic seed")
    p.add_argument("--port", type=int, default=8000, help="API server port (8000)")
    p.add_argument("--viewer-port", type=int, default=8080, help="3D viewer port (8080)")
    p.add_argument("--no-serve", action="store_true", help="stop after projecting the scans")
    p.set_defaults(func=run)


def _synthesise(folder: Path, n: int, seed: int) -> list[Path]:
    """Mangrove scans as NPZ with per-point ground truth; existing files are kept."""
    from spherelabel.io import write_scan
    from spherelabel.synthetic import generate_scan

    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    with cli_bar("synthesise scans", enabled=sys.stderr.isatty()) as bar:
        for k in range(n):
            path = folder / f"mangrove_{seed + k:03d}.npz"
            if not path.exists():
                scan = generate_scan("mangrove", seed=seed + k)
                scan.name = path.stem
                write_scan(scan, path)
            paths.append(path)
            bar((k + 1) / n, path.name)
    return paths


def _project(scans: list[Path], folder: Path) -> list[Path]:
    """Project every scan at the default 0.25° grid with every stack; done folders are kept."""
    from spherelabel.cli.project import project_one
    from spherelabel.features import FeatureParams
    from spherelabel.io import read_scan
    from spherelabel.maps import MapParams
    from spherelabel.progress import scaled
    from spherelabel.projection import GridParams
    from spherelabel.stacks import ALL_STACKS, resolve_all

    out = []
    with cli_bar("project scans", enabled=sys.stderr.isatty()) as bar:
        for k, path in enumerate(scans):
            target = folder / path.stem
            if not (target / "manifest.json").exists():
                project_one(
                    read_scan(path), target, grid=GridParams(), fparams=FeatureParams(),
                    mparams=MapParams(), stacks=resolve_all(list(ALL_STACKS)), checksum=None,
                    schema=None, previews=True,
                    progress=scaled(bar, k / len(scans), (k + 1) / len(scans)),
                )  # fmt: skip
            out.append(target)
            bar((k + 1) / len(scans), path.stem)
    return out


def _cli(*argv: str) -> list[str]:
    return [sys.executable, "-m", "spherelabel.cli.main", *argv]


def _start(argv: list[str], env: dict[str, str], log: Path) -> subprocess.Popen[bytes]:
    """A service in its own process group (so Ctrl+C can stop it and every child it forked)."""
    fh = log.open("ab")
    return subprocess.Popen(
        argv, env=env, stdout=fh, stderr=subprocess.STDOUT, start_new_session=True
    )


def _register(base: str, scans: list[Path]) -> int:
    """Log in, create the demo project once, register every scan of the import folder once."""
    import httpx

    with httpx.Client(base_url=base, timeout=30) as client:
        for _ in range(120):
            try:
                if client.get("/health").status_code == 200:
                    break
            except httpx.TransportError:
                pass
            time.sleep(0.5)
        token = client.post("/auth/login", data={"username": DEMO_USER, "password": DEMO_PASSWORD})
        token.raise_for_status()
        client.headers["Authorization"] = f"Bearer {token.json()['access_token']}"
        projects = {p["name"]: p["id"] for p in client.get("/projects").json()}
        if "demo" not in projects:
            made = client.post("/projects", json={"name": "demo", "schema_name": "mangrove3d"})
            made.raise_for_status()
            projects["demo"] = made.json()["id"]
        pid = projects["demo"]
        known = {s["name"] for s in client.get(f"/projects/{pid}/scans").json()}
        for path in scans:
            if path.stem not in known:
                reply = client.post(f"/projects/{pid}/scans/import", json={"path": path.name})
                reply.raise_for_status()
        return int(pid)


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt  # SIGTERM stops the services like Ctrl+C does


def _serve(root: Path, scans: list[Path], args: argparse.Namespace) -> int:
    """Run server, worker and viewer until Ctrl+C; register the scans in the demo project."""
    signal.signal(signal.SIGTERM, _interrupt)
    app = root / "app"
    app.mkdir(parents=True, exist_ok=True)
    env = {
        **os.environ,
        "SPHERELABEL_DATA_DIR": str(app.resolve()),
        "SPHERELABEL_IMPORT_DIR": str((root / "scans").resolve()),
    }
    subprocess.run(_cli("db", "upgrade"), env=env, check=True, capture_output=True)
    # "already exists" on a second run is fine: the account is the same
    subprocess.run(
        _cli("users", "add", DEMO_USER, "--role", "admin", "--password", DEMO_PASSWORD),
        env=env, capture_output=True,
    )  # fmt: skip
    procs = [
        _start(_cli("serve", "--port", str(args.port)), env, app / "server.log"),
        _start(_cli("worker", "--concurrency", "1"), env, app / "worker.log"),
        _start(
            _cli("viewer", "--data", str(root / "projected"), "--port", str(args.viewer_port)),
            env,
            app / "viewer.log",
        ),  # fmt: skip
    ]
    try:
        pid = _register(f"http://127.0.0.1:{args.port}/api/v1", scans)
        print(f"demo: app     http://127.0.0.1:{args.port}/  (login {DEMO_USER} / {DEMO_PASSWORD})")
        print(f"demo: project {pid} 'demo': the worker ingests {len(scans)} scans (see Jobs)")
        print(f"demo: viewer  http://127.0.0.1:{args.viewer_port}/")
        print(f"demo: API     http://127.0.0.1:{args.port}/docs ; logs in {app}; Ctrl+C stops all")
        while all(p.poll() is None for p in procs):
            time.sleep(1)
        print("demo: a service stopped; see its log in " + str(app), file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 0
    finally:
        for p in procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGINT)
        for p in procs:
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)


def run(args: argparse.Namespace) -> int:
    from spherelabel.errors import ConfigError

    if args.scans < 1:
        raise ConfigError(f"--scans must be at least 1, got {args.scans}")
    t0 = time.perf_counter()
    root: Path = args.dir
    scans = _synthesise(root / "scans", args.scans, args.seed)
    projected = _project(scans, root / "projected")
    summary = {
        "scans": [str(p) for p in scans],
        "projected": [str(p) for p in projected],
        "seconds": round(time.perf_counter() - t0, 1),
    }
    (root / "demo.json").write_text(json.dumps(summary, indent=2))
    print(
        f"demo: {len(projected)} projected scans in {root / 'projected'} ({summary['seconds']} s)"
    )
    print(f"demo: previews in {projected[0] / 'previews'}")
    return 0 if args.no_serve else _serve(root, scans, args)
