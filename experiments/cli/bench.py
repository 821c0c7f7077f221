"""``spherelabel bench io|synth|refine|api|loop|ensemble|quality``: the product's speed and quality
benchmarks. Every handler imports its benchmark (and with it torch, FastAPI or Huey) only when it
runs, so ``spherelabel --help`` stays fast."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from contracts.members import DEFAULT_MEMBERS
from spherelabel.cli.synth import positive_int

DEFAULT_LAZ = Path("../shared/data/tls/rtls_riegl_vz400i_single_scan.laz")


def register_bench(bench_subparsers: Any) -> None:
    from ..bench.ensemble_bench import register_bench as ensemble_speed
    from ..bench.ensemble_quality import register_bench as ensemble_quality

    _register_io(bench_subparsers)
    _register_synth(bench_subparsers)
    _register_refine(bench_subparsers)
    _register_api(bench_subparsers)
    _register_collab(bench_subparsers)
    _register_loop(bench_subparsers)
    ensemble_speed(bench_subparsers)
    ensemble_quality(bench_subparsers)


def _register_io(bench_subparsers: Any) -> None:
    p = bench_subparsers.add_parser(
        "io",
        help="read/write time of spherelabel.io vs bare laspy/plyfile",
        description=(
            "Times spherelabel.io against laspy.read and plyfile.PlyData.read (+ building the same "
            "numpy arrays) on a real LAZ scan and a synthetic binary PLY; medians and ratios."
        ),
    )
    p.add_argument("--json", type=Path, metavar="FILE", help="write the results as JSON here")
    p.add_argument(
        "--laz", type=Path, default=DEFAULT_LAZ, help=f"LAZ scan (default {DEFAULT_LAZ})"
    )
    p.add_argument(
        "--ply-points", type=int, default=800_000, metavar="N", help="synthetic PLY size"
    )
    p.add_argument("--repeat", type=int, default=5, metavar="K", help="runs per case (median)")
    p.set_defaults(func=_run_io)


def _run_io(args: argparse.Namespace) -> int:
    from ..bench.io_bench import run_io_bench

    table = run_io_bench(
        laz=args.laz, ply_points=args.ply_points, repeat=args.repeat, json_path=args.json
    )
    print(table)
    return 0


def _register_synth(bench_subparsers: Any) -> None:
    p = bench_subparsers.add_parser(
        "synth",
        help="time per synthetic scan per preset vs a plain numpy ray–plane cast",
        description=(
            "Generates one scan per preset --repeat times (median) and times a plain numpy "
            "ray–plane intersection of the same beams as the anchor; reports points per scan "
            "and the ratio."
        ),
    )
    p.add_argument("--json", type=Path, metavar="FILE", help="write the results as JSON here")
    p.add_argument("--repeat", type=positive_int, default=3, metavar="K", help="runs (median)")
    p.set_defaults(func=_run_synth)


def _run_synth(args: argparse.Namespace) -> int:
    from ..bench.synth_bench import run

    print(run(json_path=args.json, repeat=args.repeat))
    return 0


def _register_refine(bench_subparsers: Any) -> None:
    b = bench_subparsers.add_parser(
        "refine",
        help="Stage 3: back-projection, kNN vote, Random Forest, viewer load (synthetic scan)",
    )
    b.add_argument("--json", type=Path, metavar="OUT", help="write results as JSON")
    b.add_argument("--points", type=int, default=800_000, help="target points of the scan")
    b.add_argument("--viewer-points", type=int, default=1_000_000, help="cloud size for the viewer")
    b.add_argument("--seed", type=int, default=0)
    b.set_defaults(func=_run_refine)


def _run_refine(args: argparse.Namespace) -> int:
    from ..bench.refine_bench import run

    run(json_path=args.json, points=args.points, viewer_points=args.viewer_points, seed=args.seed)
    return 0


def _register_api(bench_sub: Any) -> None:
    api = bench_sub.add_parser(
        "api", help="concurrent simulated annotators against a real uvicorn (SQLite, PostgreSQL)"
    )
    api.add_argument("--json", dest="json_path", default=None, help="write results here")
    api.add_argument("--seconds", type=float, default=60.0, help="load duration per database")
    api.add_argument("--users", type=int, default=20, help="concurrent simulated annotators")
    api.add_argument("--scans", type=int, default=5, help="scans they share (conflicts happen)")
    api.add_argument("--server-workers", type=int, default=2, help="uvicorn worker processes")
    api.add_argument(
        "--think-ms", type=float, default=500.0, help="mean pause between actions (±50 %%)"
    )
    api.add_argument(
        "--databases", default="sqlite,postgresql", help="comma list of sqlite, postgresql"
    )
    api.add_argument(
        "--pg-url",
        default="postgresql+psycopg://postgres@127.0.0.1:5432/test",
        help="PostgreSQL server; a scratch database is created on it and dropped",
    )
    api.set_defaults(func=_run_api)


def _register_collab(bench_sub: Any) -> None:
    collab = bench_sub.add_parser(
        "collab", help="annotators painting disjoint blocks of one scan at once (merged saves)"
    )
    collab.add_argument("--json", dest="json_path", default=None, help="write results here")
    collab.add_argument("--seconds", type=float, default=60.0, help="load duration per database")
    collab.add_argument("--users", type=int, default=20, help="annotators on the one scan")
    collab.add_argument("--server-workers", type=int, default=2, help="uvicorn worker processes")
    collab.add_argument(
        "--think-ms", type=float, default=1000.0, help="mean pause between strokes (±50 %%)"
    )
    collab.add_argument(
        "--refresh-every", type=int, default=5, help="reload the whole mask every N strokes"
    )
    collab.add_argument(
        "--databases", default="sqlite,postgresql", help="comma list of sqlite, postgresql"
    )
    collab.add_argument(
        "--pg-url",
        default="postgresql+psycopg://postgres@127.0.0.1:5432/test",
        help="PostgreSQL server; a scratch database is created on it and dropped",
    )
    collab.set_defaults(func=_run_collab)


def _run_collab(args: argparse.Namespace) -> int:
    from ..bench.collab_bench import run_collab_benchmark

    return run_collab_benchmark(
        seconds=args.seconds,
        users=args.users,
        think_ms=args.think_ms,
        refresh_every=max(1, args.refresh_every),
        databases=[d.strip() for d in args.databases.split(",") if d.strip()],
        pg_url=args.pg_url,
        json_path=args.json_path,
        server_workers=args.server_workers,
    )


def _run_api(args: argparse.Namespace) -> int:
    from ..bench.api_bench import run_api_benchmark

    return run_api_benchmark(
        seconds=args.seconds,
        users=args.users,
        scans=args.scans,
        think_ms=args.think_ms,
        databases=[d.strip() for d in args.databases.split(",") if d.strip()],
        pg_url=args.pg_url,
        json_path=args.json_path,
        server_workers=args.server_workers,
    )


def _register_loop(bench_subparsers: Any) -> None:
    p = bench_subparsers.add_parser(
        "loop",
        help="the retrain loop end to end through the queue vs direct training",
        description=(
            "Corrected synthetic scans -> train job (members on a worker) -> new model version -> "
            "refreshed predictions and review queue; wall time per phase, with the same training "
            "called directly (models.train.train_member) in the same run as the baseline."
        ),
    )
    p.add_argument("--json", type=Path, metavar="FILE", help="write results as JSON")
    p.add_argument("--scans", type=int, default=10, help="corrected scans (default 10)")
    p.add_argument("--step", type=float, default=0.25, help="grid step in degrees (default 0.25)")
    p.add_argument("--members", default=",".join(DEFAULT_MEMBERS))
    p.add_argument("--stack", default="IRZ", help="feature stack of the members (default IRZ)")
    p.add_argument("--epochs", type=int, default=2)
    p.add_argument(
        "--concurrency",
        type=int,
        default=3,
        help="worker slots (parallel jobs; default 3: every member at once, one thread each)",
    )
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads per slot (default 1)")
    p.add_argument("--work", type=Path, metavar="DIR", help="keep the data here (default: temp)")
    p.add_argument("--no-docs", action="store_true", help="do not append to docs/benchmarks.md")
    p.set_defaults(func=_run_loop)


def _run_loop(args: argparse.Namespace) -> int:
    from ..bench.loop_bench import run_loop_bench

    return run_loop_bench(args)
