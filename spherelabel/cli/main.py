"""The ``spherelabel`` console script: the composition root of the CLI.

Each package owns its subcommands in a ``cli`` module exposing ``register(subparsers)`` and, for
benchmarks, ``register_bench(bench_subparsers)``. Modules are imported here by name, so the domain
core never imports ``models``/``server``/``workers``; those modules import torch/fastapi lazily
inside their handlers, so ``spherelabel --help`` stays fast. Bad input exits 2 with one line on
stderr.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence
from typing import NoReturn

from ..errors import SphereLabelError

COMMAND_MODULES: list[str] = [
    # one line per module that registers subcommands; keep sorted
    "client.cli",
    "models.cli",
    "models.experiments_cli",
    "server.cli",
    "server.report_cli",
    "spherelabel.cli.frontend_bench",
    "spherelabel.cli.io_commands",
    "spherelabel.cli.pose_bench",
    "spherelabel.cli.project",
    "spherelabel.cli.report",
    "spherelabel.cli.stage1_bench",
    "spherelabel.cli.stage3",
    "spherelabel.cli.synth",
    "workers.cli",
    "workers.demo",
]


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
    for name in COMMAND_MODULES:
        module = importlib.import_module(name)
        if hasattr(module, "register"):
            module.register(sub)
        if hasattr(module, "register_bench"):
            module.register_bench(bench_sub)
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
