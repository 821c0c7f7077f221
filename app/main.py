"""The ``spherelabel`` console script: the composition root of the CLI.

Each package owns its subcommands in a ``cli`` module exposing ``register(subparsers)``; the lab's
benchmarks expose ``register_bench(bench_subparsers)``. This shell sits above every package, so it
imports them directly; their handlers import torch, FastAPI and SQLAlchemy lazily, so
``spherelabel --help`` stays fast. Bad input exits 2 with one line on stderr.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from typing import Any, NoReturn

from client import cli as client_cli
from experiments.cli import bench as product_bench
from experiments.cli import frontend_bench, ingest_bench, pose_bench, stage1_bench, upload_bench
from experiments.cli import simulate as simulate_cli
from models import cli as models_cli
from server import cli as server_cli
from spherelabel.cli import io_commands, project, report, stage3, synth
from spherelabel.errors import SphereLabelError
from workers import cli as workers_cli

from . import demo, demo_checkpoint, report_project

Register = Callable[[Any], None]

COMMANDS: tuple[Register, ...] = (
    # one line per package module that adds subcommands
    io_commands.register,
    project.register,
    report.register,
    stage3.register,
    synth.register,
    models_cli.register,
    server_cli.register,
    workers_cli.register,
    client_cli.register,
    simulate_cli.register,
    report_project.register,
    demo.register,
    demo_checkpoint.register,
)
BENCHMARKS: tuple[Register, ...] = (
    # one line per module that adds `spherelabel bench` subcommands
    product_bench.register_bench,
    frontend_bench.register_bench,
    pose_bench.register_bench,
    stage1_bench.register_bench,
    stage1_bench.register_project_bench,
    upload_bench.register_bench,
    ingest_bench.register_bench,
)


class OneLineParser(argparse.ArgumentParser):
    """argparse, but a usage error is one line on stderr and exit code 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog="spherelabel",
        description="SphereLabel: human-in-the-loop labelling of TLS scans on spherical maps.",
    )
    parser.add_argument("--version", action="version", version="spherelabel 0.1.0")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=OneLineParser)
    bench = sub.add_parser(
        "bench", help="run a benchmark: JSON out, table appended to docs/benchmarks.md"
    )
    bench_sub = bench.add_subparsers(dest="bench", required=True, parser_class=OneLineParser)
    for register in COMMANDS:
        register(sub)
    for register in BENCHMARKS:
        register(bench_sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        code = args.func(args)
    except SphereLabelError as exc:
        print(f"spherelabel {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"spherelabel {args.command}: interrupted", file=sys.stderr)
        return 130
    return int(code or 0)


if __name__ == "__main__":
    sys.exit(main())
