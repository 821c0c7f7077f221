"""``spherelabel bench upload``: a campaign folder uploaded twice through the Python client, and
the client's throughput against curl on loopback."""

from __future__ import annotations

import argparse
from typing import Any

from spherelabel.errors import ConfigError


def register_bench(bench_sub: argparse._SubParsersAction[Any]) -> None:
    p = bench_sub.add_parser(
        "upload",
        help="upload a folder of synthetic scans twice (the second sends nothing) and the "
        "client's throughput against curl on loopback",
    )
    p.add_argument("--scans", type=int, default=12, help="scans in the folder (default 12)")
    p.add_argument("--step", type=float, default=0.25, help="beam step in degrees (0.25)")
    p.add_argument("--reps", type=int, default=3, help="interleaved curl/client runs (median)")
    p.add_argument("--json", help="write the results as JSON here")
    p.set_defaults(func=_bench_upload)


def _bench_upload(args: argparse.Namespace) -> int:
    from experiments.bench.upload_bench import run_upload_benchmark

    if args.scans < 1 or args.reps < 1 or not 0.05 <= args.step <= 5:
        raise ConfigError("--scans and --reps must be at least 1, --step within 0.05–5 degrees")
    return run_upload_benchmark(
        scans=args.scans, step=args.step, reps=args.reps, json_path=args.json
    )
