"""``spherelabel project``: scan file -> spherical grid -> features -> feature cube folder(s)."""

from __future__ import annotations

import argparse
import hashlib
import re
import sys
from pathlib import Path
from typing import Any

from ..errors import ConfigError, ScanReadError
from ..progress import ProgressFn, cli_bar, scaled
from ..stacks import ALL_STACKS, Stack, resolve_all, valid_codes

MAX_PIXELS = 25_000_000
"""Refuse grids above this (a 0.05° grid over 135° x 360° is 19.4 M pixels)."""


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "project",
        help="project a scan onto the spherical grid and write its feature cube",
        description=(
            "Read a scan, project it onto an equirectangular grid in the scanner frame, compute "
            "per-point features and write cube.npy, manifest.json, index maps, labels.png and "
            "PNG previews into --out (one sub-folder per scan when the file holds several)."
        ),
    )
    p.add_argument("file", type=Path, help="scan file (PLY, LAS/LAZ, E57, PTX, txt, NPZ)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    p.add_argument(
        "--step", type=float, default=0.25, metavar="DEG", help="angular step (default 0.25)"
    )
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
    p.add_argument("--schema", metavar="S", help="class schema of the labels (name or file)")
    p.add_argument(
        "--mean", action="store_true", help="per-pixel mean instead of the nearest point"
    )
    p.add_argument("--no-previews", action="store_true", help="skip previews/*.png")
    p.set_defaults(func=run)


def _grid(step: float) -> Any:
    from ..projection import GridParams

    cols = 360.0 / step if step > 0 else 0.0
    if not 0 < step <= 90 or abs(cols - round(cols)) > 1e-6:
        raise ConfigError(f"--step {step:g} must be in (0, 90] degrees and divide 360 (e.g. 0.25)")
    grid = GridParams.parse({"step_v_deg": step, "step_h_deg": step}, source="--step")
    h, w = grid.shape
    if h * w > MAX_PIXELS:
        raise ConfigError(f"--step {step} gives a {h} x {w} grid", hint="use a coarser step")
    return grid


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


def run(args: argparse.Namespace) -> int:
    from ..io import read_scans
    from ..maps import MapParams

    stacks = resolve_all(args.stack or list(ALL_STACKS))
    grid = _grid(args.step)
    fparams = _feature_params(args)
    mparams = MapParams(aggregate="mean" if args.mean else "winner")
    if not args.file.is_file():
        raise ScanReadError("no such file", path=args.file)
    with cli_bar(f"project {args.file.name}", enabled=sys.stderr.isatty()) as bar:
        bar(0.0, "reading")
        scans = read_scans(args.file, schema=args.schema)
        checksum = _sha256(args.file)
        if not scans:
            raise ScanReadError("the file holds no scan", path=args.file)
        names = _folder_names([s.name for s in scans])
        for k, scan in enumerate(scans):
            out = args.out / names[k] if len(scans) > 1 else args.out
            share = scaled(bar, 0.05 + 0.95 * k / len(scans), 0.05 + 0.95 * (k + 1) / len(scans))
            summary = project_one(
                scan, out, grid=grid, fparams=fparams, mparams=mparams, stacks=stacks,
                checksum=checksum, schema=args.schema, previews=not args.no_previews,
                progress=share,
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
    schema: str | None,
    previews: bool,
    progress: ProgressFn,
) -> str:
    """Project, featurise, build and save one scan; returns a one-line summary."""
    from ..features import compute_features
    from ..maps import build_cube, label_mask
    from ..projected import save_projected
    from ..projection import project
    from ..schemas import DEFAULT_SCHEMA, load_schema

    progress(0.0, "projection")
    xyz = scan.scanner_xyz()
    projection = project(xyz, grid)
    if not projection.inside.any():
        raise ScanReadError(
            f"scan {scan.name!r}: no point falls on the grid (empty grid)",
            path=scan.source,
            hint=f"the grid covers zenith {grid.zenith_min_deg}-{grid.zenith_max_deg} deg",
        )
    progress(0.1, "features")
    features = compute_features(xyz, fparams, progress=scaled(progress, 0.1, 0.7))
    progress(0.7, "maps")
    cube = build_cube(
        scan, projection, features, [s.name for s in stacks], mparams,
        feature_params=fparams, source_sha256=checksum, progress=scaled(progress, 0.7, 0.8),
    )  # fmt: skip
    progress(0.8, "writing")
    labels = palette = None
    if scan.labels is not None:
        labels = label_mask(projection, scan.labels)
        palette = load_schema(schema or scan.schema or DEFAULT_SCHEMA).palette()
    save_projected(
        out, cube, projection, labels=labels, palette=palette, previews=previews,
        point_features=features,
    )  # fmt: skip
    progress(1.0, "done")
    h, w = grid.shape
    valid = cube.manifest["valid_pixels"]
    return f"{out}: {len(cube.channels)} channels, {h} x {w} grid, {valid} pixels with points"
