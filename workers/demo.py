"""``spherelabel demo``: the main job end to end on synthetic mangrove scans.

Each step writes into the demo folder and is skipped when its output already exists, so a second run
reuses everything and is up in seconds. Steps run in order: synthesise scans (ground truth
included), project them (features, maps, previews).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from spherelabel.progress import cli_bar

DEFAULT_SCANS = 12


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "demo",
        help="run the main job on synthetic mangrove scans (reuses what exists)",
        description=__doc__.splitlines()[0],
    )
    p.add_argument("--dir", type=Path, default=Path("data/demo"), help="demo folder (data/demo)")
    p.add_argument("--scans", type=int, default=DEFAULT_SCANS, help="synthetic scans (12)")
    p.add_argument("--seed", type=int, default=0, help="first synthetic seed")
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
                    schema=None, previews=True, progress=scaled(bar, k / len(scans), (k + 1) / len(scans)),
                )  # fmt: skip
            out.append(target)
            bar((k + 1) / len(scans), path.stem)
    return out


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
    return 0
