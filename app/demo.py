"""``spherelabel demo``: the whole job on synthetic mangrove scans, then the app, in one command.

Steps, each skipped when its result already exists (so a second run is up in seconds):

1. synthesise the mangrove scans (per-point ground truth) into ``DIR/scans``, and add the real
   Riegl scan of ``../shared/data`` when it is there (no labels);
2. start the API server and a worker (one torch thread per job slot) on ``DIR/app``;
3. create the demo project with its annotation guideline and import the scans with
   ``import_labels=false``: the worker ingests them (projection, features, feature maps) and
   keeps each synthetic scan's ground truth as the ``ground_truth`` layer only (the evaluation
   reference), never as labels;
4. save *seed labels* (a few patches per class, cut from the ground truth) as label version 1;
5. the first model version: the ensemble shipped in ``models/pretrained/demo`` (trained by
   ``spherelabel demo-checkpoint`` on other synthetic scans) imported through the API
   (``POST /projects/{id}/models``) and promoted, which queues the predictions of every scan and
   so builds the review queue. With ``--train`` (or when the server refuses the checkpoint for
   the project: another grid) a train job trains the demo-size ensemble on the seeds instead,
   and its join promotes and predicts. The first retrain after corrections fine-tunes the
   active version's members (a train job's warm start);
6. write the viewer's folders from the stored artefacts (``server.viewer_folders``), start the
   3D viewer, print URLs and login.

Ctrl+C (or SIGTERM) stops every process it started.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from contracts.members import DEFAULT_MEMBERS
from spherelabel.progress import cli_bar

DEFAULT_SCANS = 12
DEMO_USER, DEMO_PASSWORD = "demo", "spherelabel-demo"
REAL_SCAN = Path(__file__).resolve().parents[1].parent / "shared/data/tls"
REAL_SCAN_FILE = "rtls_riegl_vz400i_single_scan.laz"
DEMO_CHECKPOINT = Path(__file__).resolve().parents[1] / "models/pretrained/demo"
"""The demo's starting ensemble (``spherelabel demo-checkpoint``), one ``.pt`` per member."""


@dataclass(frozen=True)
class DemoSettings:
    """What the demo builds: the project's grid and stacks and the recipe of a training
    (``--train``).

    A 0.5° grid (270 × 720 pixels), the grid the shipped checkpoint was trained on; a training
    runs the three demo-size members on the IRZ stack for 3 epochs, in parallel with one torch
    thread each (about 6 minutes on 2 idle CPU cores, docs/benchmarks.md "demo").
    """

    project: str = "demo"
    step_deg: float = 0.5
    stacks: tuple[str, ...] = ("IRZ_raw", "IRZ", "N3", "CAP", "IRZ_N3_CAP")
    members: tuple[str, ...] = DEFAULT_MEMBERS
    train_stack: str = "IRZ"
    epochs: int = 3
    seed_patches: int = 4
    seed_side: int = 9


def register(subparsers: Any) -> None:
    d = DemoSettings()
    p = subparsers.add_parser(
        "demo",
        help="the whole job on synthetic mangrove scans, then the app (reuses what exists)",
        description=(
            "The whole job on synthetic mangrove scans (ingest, seed labels, the first ensemble, "
            "predictions, review queue), then the app and the 3D viewer; reuses what exists."
        ),
    )
    p.add_argument("--dir", type=Path, default=Path("data/demo"), help="demo folder (data/demo)")
    p.add_argument("--scans", type=int, default=DEFAULT_SCANS, help="synthetic scans (12)")
    p.add_argument("--seed", type=int, default=0, help="first synthetic seed")
    p.add_argument("--step", type=float, default=d.step_deg, help="grid step in degrees (0.5)")
    p.add_argument(
        "--train",
        action="store_true",
        help="train the first ensemble on the seeds instead of importing the shipped checkpoint",
    )
    p.add_argument(
        "--epochs", type=int, default=d.epochs, help=f"training epochs ({d.epochs}; --train)"
    )
    p.add_argument(
        "--members",
        default=",".join(d.members),
        help="ensemble members of a training (the demo-size three; --train)",
    )
    p.add_argument(
        "--real",
        type=Path,
        default=REAL_SCAN / REAL_SCAN_FILE,
        metavar="FILE",
        help="a real scan added when the file exists (the shared Riegl scan)",
    )
    p.add_argument("--no-real", action="store_true", help="synthetic scans only")
    p.add_argument("--port", type=int, default=8000, help="API server port (8000)")
    p.add_argument("--viewer-port", type=int, default=8080, help="3D viewer port (8080)")
    p.add_argument(
        "--no-serve", action="store_true", help="stop every process after the pipeline (tests)"
    )
    p.set_defaults(func=run)


def _synthesise_one(path: Path, seed: int) -> Path:
    from spherelabel.io import write_scan
    from spherelabel.synthetic import generate_scan

    scan = generate_scan("mangrove", seed=seed)
    scan.name = path.stem
    write_scan(scan, path)  # atomic: an interrupted run leaves no half file
    return path


def _synthesise(folder: Path, n: int, seed: int) -> list[Path]:
    """Mangrove scans as NPZ with per-point ground truth, two at a time; existing files are kept."""
    from concurrent.futures import ProcessPoolExecutor, as_completed

    folder.mkdir(parents=True, exist_ok=True)
    paths = [folder / f"mangrove_{seed + k:03d}.npz" for k in range(n)]
    todo = [(p, seed + k) for k, p in enumerate(paths) if not p.exists()]
    with cli_bar("synthesise scans") as bar:
        if todo:
            with ProcessPoolExecutor(max_workers=min(2, len(todo))) as pool:
                futures = [pool.submit(_synthesise_one, p, s) for p, s in todo]
                for k, done in enumerate(as_completed(futures)):
                    bar((n - len(todo) + k + 1) / n, done.result().name)
        bar(1.0, "done")
    return paths


def _cli(*argv: str) -> list[str]:
    return [sys.executable, "-m", "app.main", *argv]


def _start(argv: list[str], env: dict[str, str], log: Path) -> subprocess.Popen[bytes]:
    """A service in its own process group (so Ctrl+C can stop it and every child it forked)."""
    fh = log.open("ab")
    return subprocess.Popen(
        argv, env=env, stdout=fh, stderr=subprocess.STDOUT, start_new_session=True
    )


def _stop(procs: list[subprocess.Popen[bytes]]) -> None:
    """SIGINT to every process group (the worker finishes or re-queues its jobs), then SIGTERM
    and SIGKILL to what is still running after a grace period."""
    for sig, grace in ((signal.SIGINT, 5.0), (signal.SIGTERM, 4.0), (signal.SIGKILL, 5.0)):
        alive = [p for p in reversed(procs) if p.poll() is None]  # the viewer first
        for p in alive:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, sig)
        deadline = time.monotonic() + grace
        while any(p.poll() is None for p in alive) and time.monotonic() < deadline:
            time.sleep(0.1)


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt  # SIGTERM stops the services like Ctrl+C does


class _Clock:
    """Wall time of each step, printed as it ends and kept for demo.json."""

    def __init__(self) -> None:
        self.t0 = self.last = time.perf_counter()
        self.steps: dict[str, float] = {}

    def done(self, step: str, note: str = "") -> None:
        now = time.perf_counter()
        self.steps[step] = round(now - self.last, 1)
        self.last = now
        print(f"demo: {step}: {self.steps[step]} s{'; ' + note if note else ''}", flush=True)

    @property
    def total(self) -> float:
        return round(time.perf_counter() - self.t0, 1)


def run(args: argparse.Namespace) -> int:
    from spherelabel.errors import ConfigError

    if args.scans < 1:
        raise ConfigError(f"--scans must be at least 1, got {args.scans}")
    if args.epochs < 1:
        raise ConfigError(f"--epochs must be at least 1, got {args.epochs}")
    members = tuple(m for m in args.members.split(",") if m)
    settings = DemoSettings(step_deg=args.step, epochs=args.epochs, members=members)
    signal.signal(signal.SIGTERM, _interrupt)
    signal.signal(signal.SIGINT, signal.default_int_handler)  # even when started with it ignored
    clock = _Clock()
    root: Path = args.dir
    scans_dir = root / "scans"
    files = _synthesise(scans_dir, args.scans, args.seed)
    if not args.no_real and args.real.is_file():
        target = scans_dir / args.real.name
        if not target.exists():
            shutil.copyfile(args.real, target)  # the import folder holds what it serves
        files.append(target)
    clock.done("scans", f"{len(files)} in {scans_dir}")
    app = root / "app"
    app.mkdir(parents=True, exist_ok=True)
    env = {
        **os.environ,
        "SPHERELABEL_DATA_DIR": str(app.resolve()),
        "SPHERELABEL_IMPORT_DIR": str(scans_dir.resolve()),
        # the demo's own SQLite database and queue, whatever a .env of a real deployment says
        "SPHERELABEL_DATABASE_URL": "",
        "SPHERELABEL_QUEUE_URL": "",
    }
    subprocess.run(_cli("db", "upgrade"), env=env, check=True, capture_output=True)
    # "already exists" on a second run is fine: the account is the same
    subprocess.run(
        _cli("users", "add", DEMO_USER, "--role", "admin", "--password", DEMO_PASSWORD),
        env=env, capture_output=True,
    )  # fmt: skip
    slots = str(max(2, min(len(settings.members), 4)))
    procs = [
        _start(_cli("serve", "--port", str(args.port)), env, app / "server.log"),
        _start(_cli("worker", "--concurrency", slots, "--threads", "1"), env, app / "worker.log"),
    ]
    try:
        return _pipeline(args, settings, root, files, env, procs, clock)
    except KeyboardInterrupt:
        return 0
    finally:
        _stop(procs)


def _pipeline(
    args: argparse.Namespace,
    settings: DemoSettings,
    root: Path,
    files: list[Path],
    env: dict[str, str],
    procs: list[subprocess.Popen[bytes]],
    clock: _Clock,
) -> int:
    from server.settings import Settings
    from server.viewer_folders import write_viewer_folders
    from spherelabel.schemas import load_schema

    from .demo_guideline import GUIDELINE
    from .demo_steps import DemoClient

    app = root / "app"
    base = f"http://127.0.0.1:{args.port}"
    client = DemoClient(f"{base}/api/v1", DEMO_USER, DEMO_PASSWORD)
    try:
        clock.done("server and worker up")
        pid = client.ensure_project(settings, GUIDELINE)
        client.import_scans(pid, files)
        scans = client.wait_ingest(pid)
        clock.done("ingest (projection, features, maps)", f"{len(scans)} scans")
        seeded = client.seed(scans, settings, load_schema("mangrove3d").void or 0)
        clock.done("seed labels", f"{seeded} scan(s) seeded now")
        version = None
        if not args.train:
            version, refused = client.from_checkpoint(pid, sorted(DEMO_CHECKPOINT.glob("*.pt")))
            if refused:
                print(f"demo: the shipped checkpoint does not fit: {refused}; training instead")
        if version is None:
            version = client.train(pid, settings)
        source = "checkpoint" if version["metrics"].get("imported") else "trained"
        step = "import checkpoint" if source == "checkpoint" else "train"
        clock.done(
            f"{step} + predict + review queue",
            f"model version {version['version']} ({version['name']}), "
            f"val mIoU {version['metrics'].get('val_miou')}",
        )
        items = client.review_count(pid)
        viewer = root / "viewer"
        own = Settings(data_dir=app, database_url="", queue_url="")  # the demo's SQLite, not .env's
        write_viewer_folders(own, str(pid), viewer)
        procs.append(
            _start(
                _cli(
                    "viewer", "--data", str(viewer / "data"), "--masks", str(viewer / "masks"),
                    "--predictions", str(viewer / "predictions"), "--port", str(args.viewer_port),
                    "--server", base, "--project", str(pid),
                ),
                {**env, "SPHERELABEL_TOKEN": client.token},  # the 2D-3D focus link; not in ps
                app / "viewer.log",
            )
        )  # fmt: skip
        clock.done("viewer folders")
        summary = {
            "project_id": pid,
            "scans": [s["name"] for s in scans],
            "model_version": version["version"],
            "model_source": source,
            "review_items_open": items,
            "steps_s": clock.steps,
            "total_s": clock.total,
            "settings": {
                "step_deg": settings.step_deg,
                "members": list(settings.members),
                "stack": settings.train_stack,
                "epochs": settings.epochs,
            },
        }
        (root / "demo.json").write_text(json.dumps(summary, indent=2))
    finally:
        client.close()
    print(f"demo: ready in {clock.total} s: {len(scans)} scans, model version "
          f"{version['version']}, {items} open review items")  # fmt: skip
    print(f"demo: app     {base}/  (login {DEMO_USER} / {DEMO_PASSWORD})")
    print(f"demo: review  {base}/#/review/{pid}  (project {pid} 'demo')")
    print(f"demo: viewer  http://127.0.0.1:{args.viewer_port}/")
    print(f"demo: API     {base}/docs ; logs in {app}; Ctrl+C stops all", flush=True)
    if args.no_serve:
        return 0
    while all(p.poll() is None for p in procs):
        time.sleep(1)
    print("demo: a service stopped; see its log in " + str(app), file=sys.stderr)
    return 1
