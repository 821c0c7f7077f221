"""``spherelabel bench pose``: time and accuracy of the scanner-position estimate."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from .bench import DEFAULT_LAZ


def register_bench(bench_subparsers: Any) -> None:
    p = bench_subparsers.add_parser(
        "pose",
        help="scanner-position estimate on the 1 M-point Riegl scan moved to UTM and rotated",
        description=(
            "Times spherelabel.scanner_pose.estimate_scanner_position on the real Riegl scan "
            "rotated (30° yaw, 1°/0.5° tilt) and moved to UTM (median of --repeat runs after a "
            "warm-up), against a pykdtree KD-tree build and the plain projection of the same "
            "points from the known pose; reports the error in metres, and runs synthetic scans "
            "and a merged two-station plot (which must be refused) once each. Goal ≤ 0.5 s."
        ),
    )
    p.add_argument("--json", type=Path, metavar="FILE", help="write the results as JSON here")
    p.add_argument(
        "--laz", type=Path, default=DEFAULT_LAZ, help=f"the Riegl scan (default {DEFAULT_LAZ})"
    )
    p.add_argument("--repeat", type=int, default=7, metavar="K", help="timed runs (median)")
    p.add_argument("--no-synthetic", action="store_true", help="only the Riegl case")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..bench.pose_bench import run_pose_bench

    print(
        run_pose_bench(
            laz=args.laz, repeat=args.repeat, synthetic=not args.no_synthetic, json_path=args.json
        )
    )
    return 0
