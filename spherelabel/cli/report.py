"""``spherelabel report``: an HTML evaluation report (PNG plots) of projected scans and results,
from folders (``--data``) or from a server project (``--project``, through the factory the
server's CLI module registers in ``spherelabel.report.source``)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from ..errors import ConfigError

DESCRIPTION = (
    "Write OUT/index.html, OUT/report.json and OUT/img/*.png: dataset statistics (class counts in "
    "points and pixels, point density against range and height, density maps, local roughness "
    "per class), the feature correlation matrix, and with --pred the per-class IoU, confusion "
    "matrix, precision-recall of the uncertainty maps against the errors (AUPRC) and the "
    "calibration plot; with --refined the class histograms before and after 3D refinement; with "
    "--events the annotation effort per scan and per annotator. With --project NAME everything "
    "comes from the server's database and storage instead (SPHERELABEL_* settings or .env; "
    "--data-dir overrides the data dir): the ready scans, the newest label version that is not "
    "a 3D refinement as the labels, the active model version's predictions, the newest refined "
    "label version and the annotation events; what the project lacks yet is named in the report."
)


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "report", help="HTML evaluation report of projected scans", description=DESCRIPTION
    )
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument(
        "--data",
        type=Path,
        metavar="DIR",
        help="projected scans (`spherelabel project`); labels.png is the ground truth",
    )
    src.add_argument("--project", metavar="NAME", help="a server project (database + storage)")
    p.add_argument(
        "--data-dir",
        type=Path,
        metavar="DIR",
        help="with --project: the server's data dir (default: SPHERELABEL_DATA_DIR or .env)",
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
    from ..report import ReportParams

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
    if args.project is not None:
        return _project_report(args, params)
    if args.data_dir is not None:
        raise ConfigError("--data-dir goes with --project", hint="--data DIR is a folder report")
    from ..report import FolderSource

    source = FolderSource(
        args.data,
        pred=args.pred,
        refined=args.refined,
        events=args.events,
        schema=args.schema,
        read_points=not args.no_points,
    )
    return _build(source, args, params)


def _project_report(args: argparse.Namespace, params: Any) -> int:
    from ..report.registry import open_project_source

    folder_only = [
        f"--{name}" for name in ("pred", "refined", "events", "schema") if getattr(args, name)
    ]
    if folder_only:
        raise ConfigError(
            f"{', '.join(folder_only)} go with --data, not --project",
            hint="a project report reads its predictions, labels and events from the server",
        )
    with open_project_source(args.project, args.data_dir, read_points=not args.no_points) as src:
        return _build(src, args, params)


def _build(source: Any, args: argparse.Namespace, params: Any) -> int:
    from ..progress import cli_bar
    from ..report import build_report

    with cli_bar("report") as bar:
        path = build_report(source, args.out, params, progress=bar)
    print(path)
    return 0
