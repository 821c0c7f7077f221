"""``spherelabel bench ingest``: uploaded scans ingested by a worker of 1 and 2 slots, per-scan
worker time and the cores in use, against pgeof's descriptors on the same points."""

from __future__ import annotations

import argparse
from typing import Any

from spherelabel.errors import ConfigError


def register_bench(bench_sub: argparse._SubParsersAction[Any]) -> None:
    p = bench_sub.add_parser(
        "ingest",
        help="the worker's ingest of uploaded synthetic scans (per-scan worker time, cores in "
        "use at each --concurrency) against pgeof's descriptors alone",
    )
    p.add_argument("--scans", type=int, default=4, help="scans uploaded (default 4)")
    p.add_argument("--step", type=float, default=0.25, help="beam step in degrees (0.25)")
    p.add_argument("--concurrency", default="1,2", help="worker slots to compare, comma list (1,2)")
    p.add_argument("--json", help="write the results as JSON here")
    p.set_defaults(func=_bench_ingest)


def _bench_ingest(args: argparse.Namespace) -> int:
    from experiments.bench.ingest_bench import run_ingest_benchmark

    try:
        slots = [int(c) for c in args.concurrency.split(",") if c.strip()]
    except ValueError:
        raise ConfigError(f"--concurrency {args.concurrency!r}: a comma list of integers") from None
    if args.scans < 1 or not slots or min(slots) < 1 or not 0.05 <= args.step <= 5:
        raise ConfigError(
            "--scans and every --concurrency must be at least 1, --step within 0.05–5 degrees"
        )
    return run_ingest_benchmark(
        scans=args.scans, step=args.step, concurrency=slots, json_path=args.json
    )
