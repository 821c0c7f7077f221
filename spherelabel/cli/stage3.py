"""``spherelabel viewer`` and ``spherelabel export`` (Stage 3)."""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

from ..errors import ConfigError


def register(subparsers: Any) -> None:
    v = subparsers.add_parser(
        "viewer",
        help="3D viewer (viser) of projected scans: layers, labels, virtual spheres",
        description=(
            "Serve the viser 3D viewer on --host:--port for the projected scans under --data. "
            "Colour by any feature group, label layer or uncertainty map; virtual sphere on/off."
        ),
    )
    v.add_argument("--data", type=Path, default=Path("data"), metavar="DIR", help="projected scans")
    v.add_argument("--masks", type=Path, metavar="DIR", help="current masks <scan>.png")
    v.add_argument("--predictions", type=Path, metavar="DIR", help="<scan>/pseudo_label.png, …")
    v.add_argument("--scan", metavar="NAME", help="scan to show first")
    v.add_argument("--host", default="127.0.0.1")
    v.add_argument("--port", type=int, default=8080)
    v.add_argument("--max-points", type=int, default=500_000, metavar="N", help="display budget")
    v.add_argument(
        "--server",
        metavar="URL",
        help="link with the annotate page through this server's focus channel (e.g. "
        "http://127.0.0.1:8000): canvas regions are highlighted, picked points centre the canvas",
    )
    v.add_argument(
        "--project", type=int, metavar="ID", help="with --server: the project whose scans these are"
    )
    v.add_argument(
        "--token",
        metavar="TOKEN",
        help="with --server: bearer token (default: the SPHERELABEL_TOKEN environment variable)",
    )
    v.set_defaults(func=run_viewer)

    e = subparsers.add_parser(
        "export",
        help="back-project, refine and export labelled clouds of projected scans",
        description=(
            "For every projected scan under --data: back-project its mask (occlusion-aware), "
            "refine in 3D (kNN vote, Random Forest), and write <scan>.<format> with the labels, "
            "<scan>_refined.png, <scan>_refined_color.png, <scan>_diff.png and <scan>_stage3.json."
        ),
    )
    e.add_argument("--data", type=Path, required=True, metavar="DIR", help="projected scans")
    e.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    e.add_argument("--format", choices=["ply", "las", "laz"], default="ply")
    e.add_argument(
        "--masks", type=Path, metavar="DIR", help="masks <scan>.png (default labels.png)"
    )
    e.add_argument("--knn-k", type=int, metavar="K", help="kNN vote neighbours (50)")
    e.add_argument("--vote-threshold", type=float, metavar="T", help="kNN majority share (0.8)")
    e.add_argument("--rf-confidence", type=float, metavar="P", help="forest override (0.85)")
    e.add_argument("--no-rf", action="store_true", help="skip the Random-Forest relabelling")
    e.add_argument(
        "--sphere-step", type=float, metavar="DEG", help="also write <scan>_sphere.ply at this step"
    )
    e.set_defaults(func=run_export)


def _refine_params(args: argparse.Namespace) -> Any:
    from pydantic import ValidationError

    from ..refine import RefineParams

    overrides: dict[str, Any] = {"rf": not args.no_rf}
    for key in ("knn_k", "vote_threshold", "rf_confidence"):
        if getattr(args, key) is not None:
            overrides[key] = getattr(args, key)
    try:
        return RefineParams(**overrides)
    except ValidationError as exc:
        first = exc.errors()[0]
        raise ConfigError(f"--{str(first['loc'][0]).replace('_', '-')}: {first['msg']}") from None


def run_export(args: argparse.Namespace) -> int:

    from ..export import export_projected
    from ..progress import cli_bar

    params = _refine_params(args)
    with cli_bar("export") as bar:
        records = export_projected(
            args.data,
            args.out,
            fmt=args.format,
            masks_dir=args.masks,
            refine_params=params,
            sphere_step=args.sphere_step,
            progress=bar,
        )
    for rec in records:
        if rec.skipped:
            print(f"{rec.name}: skipped ({rec.skipped})")
        else:
            print(f"{rec.name}: " + ", ".join(p.name for p in rec.files))
    return 0


def run_viewer(args: argparse.Namespace) -> int:
    from ..viewer.app import ViewerApp
    from ..viewer.source import FolderSource

    source = FolderSource(args.data, masks_dir=args.masks, predictions_dir=args.predictions)
    app = ViewerApp(
        source, host=args.host, port=args.port, scan=args.scan, max_points=args.max_points
    )
    link = _focus_link(app, args) if args.server else None
    print(f"viewer on http://{args.host}:{app.server.get_port()} (Ctrl-C to stop)")
    try:
        while True:
            time.sleep(1.0)
    finally:
        if link is not None:
            link.stop()
        app.close()


def _focus_link(app: Any, args: argparse.Namespace) -> Any:
    import os

    from ..viewer.link import FocusError, FocusLink, project_scan_ids

    token = args.token or os.environ.get("SPHERELABEL_TOKEN")
    if not token or args.project is None:
        app.close()
        raise ConfigError("--server needs --project and a token (--token or SPHERELABEL_TOKEN)")
    try:
        ids = project_scan_ids(args.server, token, args.project)
    except FocusError as exc:
        app.close()
        raise ConfigError(f"cannot list the project's scans: {exc}") from None
    linked = sorted(set(ids) & set(app.source.scans()))
    print(f"linked to {args.server}: {len(linked)} scan(s) of project {args.project}")
    return FocusLink(app, args.server, token, {n: ids[n] for n in linked}).start()
