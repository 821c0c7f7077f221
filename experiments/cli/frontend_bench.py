"""``spherelabel bench frontend``: brush-stroke frame time of the browser engine in headless
Chromium (no server needed), and with ``--server`` the time from opening a scan to its first
full render in the served app."""

from __future__ import annotations

import argparse
from typing import Any

from spherelabel.errors import ConfigError


def register_bench(bench_subparsers: Any) -> None:
    p = bench_subparsers.add_parser(
        "frontend",
        help="browser paint-canvas frame times (dirty rect vs full repaint), first render",
        description=__doc__,
    )
    p.add_argument("--json", metavar="OUT", help="write the results as JSON here")
    p.add_argument("--segments", type=int, default=200, help="segments of the scripted stroke")
    p.add_argument("--radius", type=float, default=8.0, help="brush radius in grid pixels")
    p.add_argument("--server", metavar="URL", help="a running SphereLabel server for first render")
    p.add_argument("--user", help="with --server: user name to log in as")
    p.add_argument("--password", help="with --server: that user's password")
    p.add_argument("--scan", type=int, help="with --server: the scan id to open")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from ..bench.frontend_bench import GOALS_MS, first_render, run_stroke_bench
    from ..bench.report import markdown_table, write_results

    if args.segments < 10:
        raise ConfigError(f"--segments {args.segments}: use at least 10")
    if args.server and not (args.user and args.password and args.scan):
        raise ConfigError("--server needs --user, --password and --scan")
    rows = run_stroke_bench(segments=args.segments, radius=args.radius)
    full = {(tuple(r["grid"]), r["zoom"]): r for r in rows if r["mode"] == "full"}
    table_rows = []
    for r in rows:
        grid = tuple(r["grid"])
        base = full[(grid, r["zoom"])]
        goal = GOALS_MS[(grid[0], grid[1])]
        table_rows.append(
            [
                f"{grid[0]}×{grid[1]}",
                "fit" if r["zoom"] == 0 else f"{r['zoom']:g}× zoom",
                r["mode"],
                r["mean_ms"],
                r["p95_ms"],
                f"≤ {goal:g}" if r["mode"] == "dirty" else "",
                "yes"
                if r["mode"] == "dirty" and r["p95_ms"] <= goal
                else ("no" if r["mode"] == "dirty" else ""),
                base["mean_ms"] / max(r["mean_ms"], 1e-3),
            ]
        )
    table = markdown_table(
        [
            "grid",
            "view",
            "mode",
            "mean ms/frame",
            "p95 ms",
            "goal",
            "met (p95)",
            "full ÷ this (mean)",
        ],
        table_rows,
    )
    results: dict[str, Any] = {"segments": args.segments, "radius": args.radius, "strokes": rows}
    notes = (
        f"Scripted {args.segments}-segment brush stroke (radius {args.radius:g} px) in headless "
        "Chromium (software rendering, `--disable-gpu`) on a 1280×720 canvas; a frame = "
        "LabelBuffer.segment + label-layer repaint + composite (base, pseudo-label, labels, "
        "uncertainty), ended by a 1-pixel read-back so the drawing is rasterised inside the "
        "timing. `dirty` is the app (dirty-rect repaint, cached static layers, clipped re-blit); "
        "`full-composite` re-composites every layer each frame; `full` also repaints the whole "
        "label grid (putImageData of H×W) — the baseline."
    )
    if args.server:
        fr = first_render(
            args.server.rstrip("/"), username=args.user, password=args.password, scan_id=args.scan
        )
        results["first_render"] = fr
        notes += (
            f"\n\nFirst full render of scan {args.scan} from {args.server} (open → base map, "
            "labels "
            f"and overlay arrays loaded and drawn): median {fr['median_ms']:.0f} ms over "
            f"{len(fr['runs_ms'])} runs (goal ≤ 1000 ms)."
        )
    write_results("frontend", results, table, json_path=args.json, notes=notes)
    print(table)
    if "first_render" in results:
        print(f"first render: median {results['first_render']['median_ms']:.0f} ms")
    return 0
