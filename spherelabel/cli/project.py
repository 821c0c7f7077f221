"""``spherelabel project``: scan file -> spherical grid -> features -> feature cube folder(s)."""

from __future__ import annotations

import argparse
import hashlib
import re
from pathlib import Path
from typing import Any

from ..errors import ConfigError, ScanReadError
from ..progress import ProgressFn, cli_bar, scaled
from ..stacks import ALL_STACKS, Stack, resolve_all, valid_codes
from .scan_options import add_grid_options, add_read_options, grid_for, pose_line, read_resolved


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "project",
        help="project a scan onto the spherical grid and write its feature cube",
        description=(
            "Read a scan, settle where the scanner stood (the file's pose, --scanner-position, "
            "or estimated from the points of a registered scan), project it onto an "
            "equirectangular grid in the scanner frame, compute per-point features and write "
            "cube.npy, manifest.json, index maps, labels.png, schema.json and PNG previews into "
            "--out (one sub-folder per scan when the file holds several). A merged plot is "
            "projected as a pseudo scan from --scanner-position; points hidden from there stay "
            "in the index maps for back-projection. Points off the grid's zenith range are "
            "counted and reported."
        ),
    )
    p.add_argument("file", type=Path, help="scan file (PLY, LAS/LAZ, E57, PTX, txt, NPZ)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    add_grid_options(p)
    p.add_argument(
        "--stack",
        action="extend",
        nargs="+",
        metavar="NAME",
        help=f"stacks to compute (default: all the paper's); codes {valid_codes()}, joined with _",
    )
    radius = p.add_mutually_exclusive_group()
    radius.add_argument(
        "--radius", type=float, metavar="R", help="neighbourhood radius in m (0.06)"
    )
    radius.add_argument("--adaptive", action="store_true", help="adaptive radius (k-NN distance)")
    add_read_options(p)
    p.add_argument(
        "--mean", action="store_true", help="per-pixel mean instead of the nearest point"
    )
    p.add_argument("--no-previews", action="store_true", help="skip previews/*.png")
    p.set_defaults(func=run)


def _feature_params(args: argparse.Namespace) -> Any:
    from pydantic import ValidationError

    from ..features import FeatureParams

    overrides: dict[str, Any] = {"adaptive": bool(args.adaptive)}
    if args.radius is not None:
        overrides["radius"] = args.radius
    try:
        return FeatureParams(**overrides)
    except ValidationError as exc:
        first = exc.errors()[0]
        raise ConfigError(f"--radius: {first['msg']}") from None


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _folder_names(names: list[str]) -> list[str]:
    """File-system-safe, unique sub-folder names for the scans of one file."""
    out: list[str] = []
    for k, name in enumerate(names):
        safe = re.sub(r"[^A-Za-z0-9._-]+", "_", name.rsplit("/", 1)[-1]).strip("._") or f"scan{k}"
        out.append(safe if safe not in out else f"{safe}_{k}")
    return out


def _label_map(args: argparse.Namespace, schema: Any) -> dict[str, int] | None:
    """The --label-map as JSON-ready {source id: schema id} (manifest keys are strings)."""
    from ..schemas import load_label_map

    if args.label_map is None:
        return None
    return {str(k): v for k, v in load_label_map(args.label_map, schema).items()}


def run(args: argparse.Namespace) -> int:
    from ..maps import MapParams
    from ..schemas import load_schema

    stacks = resolve_all(args.stack or list(ALL_STACKS))
    fparams = _feature_params(args)
    mparams = MapParams(aggregate="mean" if args.mean else "winner")
    if not args.file.is_file():
        raise ScanReadError("no such file", path=args.file)
    with cli_bar(f"project {args.file.name}") as bar:
        bar(0.0, "reading")
        scans = read_resolved(args)
        schema = load_schema(args.schema) if args.schema else None
        grids = [grid_for(scan, args) for scan in scans]
        reading = {"label_map": _label_map(args, schema), "labels": args.labels}
        checksum = _sha256(args.file)
        if not scans:
            raise ScanReadError("the file holds no scan", path=args.file)
        names = _folder_names([s.name for s in scans])
        for k, scan in enumerate(scans):
            out = args.out / names[k] if len(scans) > 1 else args.out
            share = scaled(bar, 0.05 + 0.95 * k / len(scans), 0.05 + 0.95 * (k + 1) / len(scans))
            summary = project_one(
                scan, out, grid=grids[k], fparams=fparams, mparams=mparams, stacks=stacks,
                checksum=checksum, schema=schema, previews=not args.no_previews,
                progress=share, reading=reading,
            )  # fmt: skip
            print(summary)
    return 0


def project_one(
    scan: Any,
    out: Path,
    *,
    grid: Any,
    fparams: Any,
    mparams: Any,
    stacks: list[Stack],
    checksum: str | None,
    schema: str | Any | None,
    previews: bool,
    progress: ProgressFn,
    reading: dict[str, Any] | None = None,
) -> str:
    """Project, featurise, build and save one scan; returns its summary (a line, then the
    scanner's and, when points fell off the zenith range, that account).

    ``reading``: how the file was read (``label_map``, ``labels``), kept in the manifest's
    ``source`` so that export reads the points and labels back the same way.
    """
    from ..features import compute_features
    from ..maps import build_cube, label_mask
    from ..projected import save_projected
    from ..projection import project
    from ..schemas import DEFAULT_SCHEMA, ClassSchema, load_schema

    progress(0.0, "projection")
    xyz = scan.scanner_xyz()
    projection = project(xyz, grid)
    if not projection.inside.any():
        raise ScanReadError(
            f"scan {scan.name!r}: no point falls on the grid (empty grid)",
            path=scan.source,
            hint=f"the grid covers zenith {grid.zenith_min_deg:g}-{grid.zenith_max_deg:g} deg; "
            "widen it with --zenith auto|full|MIN,MAX",
        )
    progress(0.1, "features")
    features = compute_features(xyz, fparams, progress=scaled(progress, 0.1, 0.7))
    progress(0.7, "maps")
    cube = build_cube(
        scan, projection, features, [s.name for s in stacks], mparams,
        feature_params=fparams, source_sha256=checksum, progress=scaled(progress, 0.7, 0.8),
    )  # fmt: skip
    progress(0.8, "writing")
    cube.manifest["source"]["reading"] = reading or {}
    labels = palette = classes = None
    if scan.labels is not None:
        labels = label_mask(projection, scan.labels)
        if isinstance(schema, ClassSchema):
            classes = schema
        else:
            classes = load_schema(schema or scan.schema or DEFAULT_SCHEMA)
        palette = classes.palette()
    save_projected(
        out, cube, projection, labels=labels, palette=palette, previews=previews,
        point_features=features, schema=classes,
    )  # fmt: skip
    progress(1.0, "done")
    h, w = grid.shape
    valid = cube.manifest["valid_pixels"]
    lines = [
        f"{out}: {len(cube.channels)} channels, {h} x {w} grid "
        f"(zenith {grid.zenith_min_deg:g}-{grid.zenith_max_deg:g}°), {valid} pixels with points",
        f"  {pose_line(scan)}",
    ]
    if (off := projection.off_grid_line()) is not None:
        lines.append(f"  {off}")
    return "\n".join(lines)
