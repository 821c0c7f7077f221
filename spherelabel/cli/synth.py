"""``spherelabel synth``: write synthetic labelled TLS scans."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from ..errors import ConfigError

PRESET_NAMES = ("mangrove", "forest", "urban")
FORMAT_SUFFIX = {"ply": ".ply", "laz": ".laz", "npz": ".npz"}
MANIFEST = "synth.json"
"""Written next to the scans: preset, scanner parameters, seeds and point counts."""


def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def _seed(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value}")
    return value


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "synth",
        help="write synthetic TLS scans with per-point ground-truth labels",
        description=(
            "Ray-cast procedural scenes from a scanner at the origin (beams every 0.25° in "
            "zenith × 0.225° in azimuth over zenith 45–180°, first hit, 50 m range, ~1 cm range "
            "noise, intensity from reflectance, range and incidence) and write one labelled "
            "file per scan into --out, with synth.json (parameters, seeds, counts). Presets: "
            "mangrove (Mangrove3D classes), forest (ForestSemantic), urban (Semantic3D). The "
            "same --seed gives identical files."
        ),
    )
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    p.add_argument("--scans", type=positive_int, default=1, metavar="N", help="scans (default 1)")
    p.add_argument("--seed", type=_seed, default=0, metavar="S", help="first seed (scan i: S+i)")
    p.add_argument("--preset", choices=PRESET_NAMES, default="mangrove", help="scene (mangrove)")
    p.add_argument(
        "--format", dest="fmt", choices=sorted(FORMAT_SUFFIX), default="npz", help="file format"
    )
    p.add_argument(
        "--inverted",
        action="store_true",
        help="scanner upside down (blind cone below; project with an inverted grid)",
    )
    p.add_argument(
        "--step",
        type=float,
        metavar="DEG",
        help="beam step in zenith and azimuth instead of 0.25° × 0.225° (coarse, quick scans)",
    )
    p.add_argument(
        "--offset",
        type=float,
        nargs=3,
        metavar=("X", "Y", "Z"),
        help="world position of the scanner, e.g. 500000 4000000 10 (georeferenced)",
    )
    p.set_defaults(func=run_synth)


def _params(args: argparse.Namespace) -> Any:
    from pydantic import ValidationError

    from ..synthetic import SynthParams

    options: dict[str, Any] = {"inverted": bool(args.inverted)}
    if args.step is not None:
        options["step_v_deg"] = options["step_h_deg"] = args.step
    if args.offset is not None:
        options["offset"] = tuple(args.offset)
    try:
        return SynthParams(**options)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"]) or "options"
        raise ConfigError(f"invalid synthetic scanner {where}: {first['msg']}") from None


def run_synth(args: argparse.Namespace) -> int:
    from ..io import write_scan
    from ..progress import cli_bar
    from ..synthetic import generate_scan

    params = _params(args)
    out: Path = args.out
    if out.exists() and not out.is_dir():
        raise ConfigError("is not a folder", path=out, hint="give a folder for --out")
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for i in range(args.scans):
        with cli_bar(f"scan {i + 1}/{args.scans}") as bar:
            scan = generate_scan(args.preset, args.seed + i, params, bar)
        path = write_scan(scan, out / f"{scan.name}{FORMAT_SUFFIX[args.fmt]}", fmt=args.fmt)
        written.append({"file": path.name, "seed": args.seed + i, "points": len(scan)})
        print(f"{path}  {len(scan):,} points  schema {scan.schema}")
    manifest = {"preset": args.preset, "schema": scan.schema, "params": params.model_dump()}
    (out / MANIFEST).write_text(json.dumps({**manifest, "scans": written}, indent=2) + "\n")
    return 0
