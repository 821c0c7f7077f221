"""``spherelabel report``: an HTML evaluation report (PNG plots) of projected scans and results."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from ..errors import ConfigError

DESCRIPTION = (
    "Write OUT/index.html, OUT/report.json and OUT/img/*.png: dataset statistics (class counts in "
    "points and pixels, point density against range and height, density maps, local roughness "
    "per class), the feature correlation matrix, and with --pred the per-class IoU, confusion "
    "matrix, precision-recall of the uncertainty maps against the errors (AUPRC) and the "
    "calibration plot; with --refined the class histograms before and after 3D refinement; with "
    "--events the annotation effort per scan and per annotator. Inputs are folders for now; a "
    "server project (--project NAME) is later work and will plug into the same report source."
)


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "report", help="HTML evaluation report of projected scans", description=DESCRIPTION
    )
    p.add_argument(
        "--data",
        type=Path,
        required=True,
        metavar="DIR",
        help="projected scans (`spherelabel project`); labels.png is the ground truth",
    )
    p.add_argument("--pred", type=Path, metavar="DIR", help="`spherelabel predict` output")
    p.add_argument("--refined", type=Path, metavar="DIR", help="`spherelabel export` output")
    p.add_argument(
        "--events",
        type=Path,
        metavar="FILE",
        help="annotation events export (JSON or CSV: scan, user, pixels_changed, active_seconds)",
    )
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="report folder")
    p.add_argument("--schema", metavar="S", help="class schema (default: the scans' own)")
    p.add_argument(
        "--roughness-radius",
        type=float,
        default=0.06,
        metavar="M",
        help="neighbourhood radius of the roughness (m, default 0.06 as the paper)",
    )
    p.add_argument(
        "--roughness-neighbours",
        type=int,
        default=60,
        metavar="K",
        help="nearest neighbours kept at most (default 60 as the paper)",
    )
    p.add_argument(
        "--roughness-min-neighbours",
        type=int,
        default=10,
        metavar="K",
        help="fewer neighbours (itself included): excluded from the roughness (default 10)",
    )
    p.add_argument(
        "--no-points",
        action="store_true",
        help="do not read the scan files (no point counts, no roughness)",
    )
    p.add_argument("--no-roughness", action="store_true", help="skip the roughness statistics")
    p.add_argument(
        "--density-maps", type=int, default=2, metavar="N", help="density maps drawn (default 2)"
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from pydantic import ValidationError

    from ..features import FeatureParams
    from ..progress import cli_bar
    from ..report import FolderSource, ReportParams, build_report

    try:
        params = ReportParams(
            roughness=FeatureParams(
                radius=args.roughness_radius,
                max_neighbors=args.roughness_neighbours,
                min_neighbors=args.roughness_min_neighbours,
            ),
            compute_roughness=not args.no_roughness,
            density_maps=args.density_maps,
        )
    except ValidationError as exc:
        first = exc.errors()[0]
        raise ConfigError(f"report option {first['loc'][-1]}: {first['msg']}") from None
    source = FolderSource(
        args.data,
        pred=args.pred,
        refined=args.refined,
        events=args.events,
        schema=args.schema,
        read_points=not args.no_points,
    )
    with cli_bar("report", enabled=sys.stderr.isatty()) as bar:
        path = build_report(source, args.out, params, progress=bar)
    print(path)
    return 0
