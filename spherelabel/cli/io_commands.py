"""``spherelabel info``: what a scan file holds."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from .scan_options import add_grid_options, add_read_options, grid_for, read_resolved


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "info",
        help="show what a scan file holds: points, fields, extent, pose, the grid",
        description=(
            "Read a scan file and print, per scan: point count, fields, labels, bounding box, "
            "the scanner pose and where it came from (the file, --scanner-position, or "
            "estimated from the points of a registered scan), range and zenith statistics in "
            "the scanner frame, and the grid `spherelabel project` would use with the same "
            "options (default 0.25°, zenith range auto from the scan). Bad input, or a cloud "
            "with no convincing scanner position (a merged plot), exits 2."
        ),
    )
    p.add_argument(
        "file", type=Path, help="scan file (PLY, LAS/LAZ, E57, PTX, txt, bin, NPZ, xyz/csv)"
    )
    add_read_options(p)
    add_grid_options(p)
    p.add_argument("--json", action="store_true", help="print machine-readable JSON instead")
    p.set_defaults(func=run_info)


def _fmt_stats(stats: dict[str, float], unit: str) -> str:
    if not stats:
        return "-"
    keys = ("min", "median", "p99", "max")
    return "  ".join(f"{k} {stats[k]:.2f}{unit}" for k in keys)


def _pose_lines(info: dict[str, Any]) -> list[str]:
    where = {
        "file": "from the file",
        "given": "given (--scanner-position)",
        "estimated": "estimated from the points",
    }.get(info.get("pose_provenance") or "", "not settled")
    est = info.get("pose_estimate")
    if est:
        where += (
            f" in {est['seconds']:.2f} s: score {est['score']:.3f} (dispersion "
            f"{est['dispersion']:.3f}, hidden {100 * est['hidden']:.1f}%, sharpness "
            f"{est['sharpness']:.3f})"
        )
    if info["pose_is_identity"]:
        return [f"identity (scanner at the world origin, axes as the file's), {where}"]
    t = info["scanner_position"]
    rows = [" ".join(f"{v:9.5f}" for v in row[:3]) for row in info["pose"][:3]]
    return [f"scanner at ({t[0]:.3f}, {t[1]:.3f}, {t[2]:.3f}), {where}; rotation rows:"] + [
        f"  {r}" for r in rows
    ]


def format_info(info: dict[str, Any], index: int, count: int) -> str:
    """The human-readable block of one scan of ``spherelabel info``."""
    lines = [f"scan {info['name']} ({index + 1} of {count})"]

    def row(key: str, value: str) -> None:
        lines.append(f"  {key:<12}{value}")

    row(
        "points",
        f"{info['points']:,} (in file {info['points_in_file']:,}, "
        f"dropped non-finite {info['dropped_non_finite']:,})",
    )
    row("fields", ", ".join(f"{k} {v}" for k, v in info["fields"].items()))
    labels = info["labels"]
    if labels is None:
        row("labels", "none")
    else:
        classes = "; ".join(f"{k} {v:,}" for k, v in labels["classes"].items())
        row(
            "labels",
            f"schema {labels['schema']}: {classes or '-'}; not labelled {labels['unlabelled']:,}",
        )
    lo, hi = info["bbox_min"], info["bbox_max"]
    row("bbox (m)", "   ".join(f"{a} {lo[i]:.3f} .. {hi[i]:.3f}" for i, a in enumerate("xyz")))
    row("offset", " ".join(f"{v:.3f}" for v in info["offset"]))
    pose = _pose_lines(info)
    row("pose", pose[0])
    lines += [f"  {'':<12}{extra}" for extra in pose[1:]]
    row("range", _fmt_stats(info["range_m"], " m"))
    row("zenith", _fmt_stats(info["zenith_deg"], "°"))
    g = info["grid"]
    h, w = g["shape"]
    row(
        "grid",
        f"{g['step_v_deg']}° × {g['step_h_deg']}°, "
        f"zenith {g['zenith_min_deg']:g}–{g['zenith_max_deg']:g}° -> {h} × {w} "
        f"({g['pixels']:,} pixels); {100 * g['fraction_inside']:.1f}% of points inside",
    )
    if g.get("off_grid"):
        row(
            "off grid",
            f"{g['off_grid']:,} points ({100 * g['off_grid'] / max(info['points'], 1):.1f} %) "
            f"outside the zenith range: {g['above']:,} above, {g['below']:,} below "
            "(widen with --zenith auto|full|MIN,MAX)",
        )
    if info["crs"]:
        row("crs", info["crs"][:100])
    for note in info["notes"]:
        row("note", note)
    return "\n".join(lines)


def run_info(args: argparse.Namespace) -> int:
    from ..io import detect_format
    from ..io.summary import summarize
    from ..schemas import load_schema

    schema = load_schema(args.schema) if args.schema else None
    scans = read_resolved(args)
    fmt = args.fmt or detect_format(args.file)
    infos = [summarize(scan, grid_for(scan, args), schema=schema) for scan in scans]
    if args.json:
        json.dump({"file": str(args.file), "format": fmt, "scans": infos}, sys.stdout, indent=2)
        sys.stdout.write("\n")
        return 0
    size = args.file.stat().st_size
    print(f"file {args.file} (format {fmt}, {size / 2**20:.1f} MiB, {len(scans)} scan(s))")
    for i, info in enumerate(infos):
        print(format_info(info, i, len(infos)))
    return 0
