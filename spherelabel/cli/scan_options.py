"""Options that ``info`` and ``project`` share: labels, scanner position, the spherical grid."""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

from ..errors import ConfigError, ScannerPoseError

MAX_PIXELS = 25_000_000
"""Refuse grids above this (a 0.05° grid over 135° x 360° is 19.4 M pixels)."""
DEFAULT_STEP = 0.25
ZENITH_HELP = (
    "zenith range of the grid: auto (default: every point of the scan, rounded out to whole "
    "steps), full (0-180), paper (45-180) or MIN,MAX in degrees"
)


def add_read_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--format", dest="fmt", metavar="F", help="format name instead of detecting it")
    p.add_argument("--schema", metavar="S", help="class schema of the labels (name or file)")
    p.add_argument(
        "--label-map",
        type=Path,
        metavar="FILE",
        help="the file's own label ids -> schema ids: TOML (1000 = 1, or a class name) or CSV "
        "(source,target); 255 = not labelled",
    )
    p.add_argument(
        "--labels",
        metavar="FIELD",
        help="which per-point property holds the labels (e.g. classification for LAS), or none",
    )
    p.add_argument(
        "--scanner-position",
        metavar="X,Y,Z",
        help="where the scanner stood, in the file's coordinates (registered scans, merged "
        "plots: project a pseudo scan from there); default: the file's pose, else estimated",
    )


def add_grid_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--step",
        type=float,
        metavar="DEG",
        help=f"angular step of both axes (default {DEFAULT_STEP})",
    )
    p.add_argument("--step-v", type=float, metavar="DEG", help="zenith step (default --step)")
    p.add_argument("--step-h", type=float, metavar="DEG", help="azimuth step (default --step)")
    p.add_argument("--zenith", default="auto", metavar="RANGE", help=ZENITH_HELP)


def read_resolved(args: argparse.Namespace) -> list[Any]:
    """The file's scans, each with its scanner pose settled (``resolve_scanner_pose``)."""
    from ..io import read_scans
    from ..scanner_pose import resolve_scanner_pose
    from ..schemas import load_schema

    schema = load_schema(args.schema) if args.schema else None
    scans = read_scans(
        args.file, fmt=args.fmt, schema=schema, label_map=args.label_map, labels=args.labels
    )
    given = args.scanner_position
    if given is not None and len(scans) != 1:
        raise ScannerPoseError(
            f"--scanner-position given but the file holds {len(scans)} scans",
            path=args.file,
            hint="their poses come from the file",
        )
    return [resolve_scanner_pose(scan, given=given) for scan in scans]


def _step(value: float | None, fallback: float, option: str) -> float:
    step = fallback if value is None else value
    if not (math.isfinite(step) and 0 < step <= 90):
        raise ConfigError(f"{option} {step:g} must be in (0, 90] degrees (e.g. 0.25)")
    return step


def _zenith(text: str) -> tuple[float, float] | None:
    """(min, max) degrees, or None for auto."""
    key = text.strip().lower()
    if key == "auto":
        return None
    if key == "full":
        return 0.0, 180.0
    if key == "paper":
        return 45.0, 180.0
    try:
        lo, hi = (float(v) for v in key.split(","))
    except ValueError:
        raise ConfigError(
            f"--zenith {text!r} is not auto, full, paper or MIN,MAX", hint="e.g. --zenith 85,120"
        ) from None
    if not (0 <= lo < hi <= 180):
        raise ConfigError(f"--zenith {text!r}: need 0 <= MIN < MAX <= 180 degrees")
    return lo, hi


def grid_for(scan: Any, args: argparse.Namespace) -> Any:
    """The GridParams of ``scan`` from --step/--step-v/--step-h/--zenith (auto: from the scan)."""
    from ..projection import GridParams, auto_zenith_range

    step = _step(args.step, DEFAULT_STEP, "--step")
    step_v = _step(args.step_v, step, "--step-v")
    step_h = _step(args.step_h, step, "--step-h")
    cols = 360.0 / step_h
    if abs(cols - round(cols)) > 1e-6:
        raise ConfigError(f"the azimuth step {step_h:g} must divide 360 (e.g. 0.25, 0.2, 0.1)")
    zenith = _zenith(args.zenith)
    lo, hi = zenith if zenith else auto_zenith_range(scan.scanner_xyz(), step_v)
    grid = GridParams.parse(
        {"step_v_deg": step_v, "step_h_deg": step_h, "zenith_min_deg": lo, "zenith_max_deg": hi},
        source="--step/--zenith",
    )
    h, w = grid.shape
    if h * w > MAX_PIXELS:
        raise ConfigError(
            f"steps {step_v:g}° x {step_h:g}° over zenith {lo:g}-{hi:g}° give a {h} x {w} grid",
            hint=f"at most {MAX_PIXELS:,} pixels: use coarser steps",
        )
    return grid


def pose_line(scan: Any) -> str:
    """One line: where the scanner stands and where that came from."""
    t = scan.scanner_position
    text = f"scanner at ({t[0]:.3f}, {t[1]:.3f}, {t[2]:.3f}), {scan.pose_provenance or 'unknown'}"
    est = scan.pose_estimate
    if est:
        text += f" in {est['seconds']:.2f} s (score {est['score']:.3f})"
    return text
