"""``spherelabel bench features``: Stage 1 (projection, features, maps) against its anchors."""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path
from typing import Any

from spherelabel.errors import ConfigError


def register_bench(bench: Any) -> None:
    p = bench.add_parser(
        "features",
        help="time Stage 1 against pgeof, open3d and jakteristics (same points, same run)",
        description=(
            "Projection + normals/eigen-descriptors + every map and stack, each in a fresh "
            "process (peak memory = its VmHWM), against pgeof, open3d and jakteristics at "
            "radius 0.06 m / 50 nearest; accuracy against a brute-force exact neighbourhood; "
            "scaling at 0.2, 0.8 and 3.2 M synthetic points. Default inputs: the real Riegl scan "
            "(when ../shared/data has it) and a 0.8 M-point synthetic scan."
        ),
    )
    p.add_argument("--input", metavar="FILE", help="a scan file instead of the default cases")
    p.add_argument(
        "--points", type=int, metavar="N", help="keep N points (a contiguous azimuth sector)"
    )
    p.add_argument("--json", metavar="OUT", help="write the results as JSON here")
    p.add_argument("--repeat", type=int, default=3, help="timed runs per measurement (median)")
    p.add_argument("--no-scaling", action="store_true", help="skip the 0.2/0.8/3.2 M scaling runs")
    p.add_argument(
        "--jakteristics-timeout",
        type=float,
        default=240.0,
        metavar="S",
        help="give up on jakteristics after S seconds, then run it on a 100 k subsample",
    )
    p.add_argument(
        "--blas-threads",
        type=int,
        metavar="N",
        help="OPENBLAS_NUM_THREADS for every measurement (default: the environment's)",
    )
    p.add_argument(
        "--workdir",
        type=Path,
        default=Path(tempfile.gettempdir()) / "spherelabel-bench-features",
        help="scratch folder for the prepared inputs",
    )
    p.set_defaults(func=_bench_features)


def _bench_features(args: argparse.Namespace) -> int:
    from ..bench.features_bench import run

    if args.input and not Path(args.input).is_file():
        raise ConfigError("no such file", path=args.input)
    if args.points is not None and args.points < 1000:
        raise ConfigError(f"--points must be >= 1000, got {args.points}")
    if args.repeat < 1:
        raise ConfigError(f"--repeat must be >= 1, got {args.repeat}")
    run(
        input_file=args.input,
        points=args.points,
        json_path=args.json,
        repeat=args.repeat,
        scaling=not args.no_scaling and not args.input,
        jak_timeout=args.jakteristics_timeout,
        workdir=args.workdir,
        blas_threads=args.blas_threads,
        log=lambda line: print(f"bench features: {line}", file=sys.stderr, flush=True),
    )
    return 0


def register_project_bench(bench: Any) -> None:
    p = bench.add_parser(
        "project",
        help="the whole `spherelabel project` command (fresh processes) against pgeof alone",
        description=(
            "Times whole `spherelabel project FILE` processes — warm, warm without previews, and "
            "cold (an empty numba cache) — against pgeof's radius search + descriptors alone on "
            "the same points, in the same run. Default scan: the real Riegl scan."
        ),
    )
    p.add_argument("--input", type=Path, metavar="FILE", help="the scan (default: the Riegl scan)")
    p.add_argument("--repeat", type=int, default=3, help="timed runs per warm case (median)")
    p.add_argument("--json", metavar="OUT", help="write the results as JSON here")
    p.set_defaults(func=_bench_project)


def _bench_project(args: argparse.Namespace) -> int:
    from ..bench.project_bench import RIEGL, run

    scan = args.input or RIEGL
    if not scan.is_file():
        raise ConfigError("no such scan file", path=scan, hint="pass --input FILE")
    if args.repeat < 1:
        raise ConfigError(f"--repeat must be >= 1, got {args.repeat}")
    run(
        scan=scan,
        repeat=args.repeat,
        json_path=args.json,
        log=lambda line: print(f"bench project: {line}", file=sys.stderr, flush=True),
    )
    return 0
