"""``spherelabel bench pose``: the scanner-position estimate on a registered 1 M-point scan.

The real Riegl VZ-400i scan (scanner at its origin) is rotated 30° about z after a small tilt
(roll 1°, pitch 0.5°) and moved to a UTM position, then held as a registered export holds it
(float32 relative to the kilometre-rounded mean, no pose). The estimate runs ``repeat`` times
after one warm-up (the numba kernels compile once per install); the median is the figure, the
goal is at most ``GOAL_S``. Anchors timed in the same run on the same points: building a pykdtree
KD-tree (what any neighbour search on the cloud costs first) and the plain projection onto the
paper's grid from the known pose. Accuracy: the distance of the estimate to the true position.
Synthetic scans (mangrove, forest, urban) moved the same way and a plot merged from two stations
(which must be refused) are run once each.
"""

from __future__ import annotations

import os
import statistics
import time
from pathlib import Path
from typing import Any

import numpy as np

from spherelabel.errors import ConfigError
from spherelabel.io import read_scan
from spherelabel.projection import GridParams, project
from spherelabel.scan import Scan
from spherelabel.scanner_pose import check_position, estimate_scanner_position

from .report import markdown_table, timeit, write_results

GOAL_S = 0.5
GOAL_ERROR_M = 0.2
UTM = np.array([512_345.0, 6_543_210.0, 123.0])
YAW_DEG, ROLL_DEG, PITCH_DEG = 30.0, 1.0, 0.5


def rotation(yaw_deg: float, roll_deg: float, pitch_deg: float) -> np.ndarray:
    """(3, 3) rotation: yaw about z after roll about x and pitch about y."""
    a, r, p = np.radians([yaw_deg, roll_deg, pitch_deg])
    rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    rx = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
    ry = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
    return np.asarray(rz @ rx @ ry)


def registered_copy(scanner_frame: np.ndarray, position: np.ndarray, name: str) -> Scan:
    """(N, 3) scanner-frame points as a registered export at ``position``: no pose."""
    rot = rotation(YAW_DEG, ROLL_DEG, PITCH_DEG)
    world = scanner_frame.astype(np.float64) @ rot.T + position
    offset = np.round(world.mean(axis=0) / 1000) * 1000
    return Scan(xyz=(world - offset).astype(np.float32), offset=offset, name=name)


def _estimate_case(scan: Scan, truth: np.ndarray | None, repeat: int) -> dict[str, Any]:
    estimate_scanner_position(scan)  # warm-up: compiled kernels, page cache
    runs, cpu, last = [], [], None
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        last = estimate_scanner_position(scan)
        runs.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    assert last is not None
    error = None if truth is None else float(np.linalg.norm(last.position - truth))
    return {
        "points": len(scan),
        "median_s": statistics.median(runs),
        "runs_s": runs,
        "cpu_s": statistics.median(cpu),
        "error_m": error,
        "convincing": last.convincing,
        "estimate": last.to_dict(),
    }


def _anchors(scan: Scan, truth: np.ndarray, repeat: int) -> dict[str, float]:
    from pykdtree.kdtree import KDTree

    posed = scan.with_pose(np.block([[np.eye(3), truth[:, None]], [np.zeros((1, 3)), 1.0]]))
    project(posed.scanner_xyz()[:1000])  # warm-up
    kd, _ = timeit(lambda: KDTree(scan.xyz), repeat=repeat)
    proj, _ = timeit(lambda: project(posed.scanner_xyz(), GridParams()), repeat=repeat)
    check, _ = timeit(lambda: check_position(scan, truth), repeat=repeat)
    return {"pykdtree_build_s": kd, "projection_s": proj, "check_position_s": check}


def _synthetic_cases() -> dict[str, dict[str, Any]]:
    from spherelabel.synthetic import generate_plot, generate_scan

    cases: dict[str, dict[str, Any]] = {}
    for preset in ("mangrove", "forest", "urban"):
        scan = generate_scan(preset, 0)
        moved = registered_copy(scan.scanner_xyz(), UTM, f"synthetic {preset}")
        cases[f"synthetic {preset}"] = _estimate_case(moved, UTM, 1)
    stations = np.array([[0.0, 0.0], [8.0, 4.0]])
    plot = generate_plot("forest", 1, stations)
    parts = [s.scanner_xyz() + [*xy, 0.0] for s, xy in zip(plot, stations, strict=True)]
    merged = np.concatenate(parts)
    cases["merged 2-station forest plot"] = _estimate_case(
        registered_copy(merged, UTM, "merged"), None, 1
    )
    return cases


def run_pose_bench(
    *, laz: Path, repeat: int = 7, synthetic: bool = True, json_path: Path | None = None
) -> str:
    """Run the benchmark; returns the markdown table (also appended to docs/benchmarks.md)."""
    if repeat < 1:
        raise ConfigError(f"--repeat must be >= 1, got {repeat}")
    if not laz.is_file():
        raise ConfigError("no such scan file", path=laz, hint="pass --laz FILE")
    riegl = read_scan(laz)
    scan = registered_copy(riegl.scanner_xyz(), UTM, "Riegl VZ-400i in UTM")
    main = _estimate_case(scan, UTM, repeat)
    anchors = _anchors(scan, UTM, repeat)
    cases = {"Riegl VZ-400i, UTM, rotated + tilted": main}
    if synthetic:
        cases.update(_synthetic_cases())
    rows = []
    for name, case in cases.items():
        est = case["estimate"]
        rows.append(
            [
                name,
                f"{case['points']:,}",
                case["median_s"],
                case["cpu_s"],
                len(case["runs_s"]),
                "-" if case["error_m"] is None else f"{case['error_m']:.3f}",
                "yes" if case["convincing"] else f"no ({est['reason'].split(' (')[0]})",
                est["evaluations"],
            ]
        )
    headers = [
        "case", "points", "estimate s (median)", "CPU s", "runs", "error m", "convincing", "evals"
    ]  # fmt: skip
    table = markdown_table(headers, rows)
    anchor_rows = [
        ["pykdtree KD-tree build, same points", anchors["pykdtree_build_s"]],
        ["projection onto the 0.25° grid from the known pose", anchors["projection_s"]],
        ["check of a given position (scanner-frame files)", anchors["check_position_s"]],
    ]
    table += "\n\nAnchors (same run, same 1 M points, medians):\n\n" + markdown_table(
        ["anchor", "s"], anchor_rows
    )
    met = main["median_s"] <= GOAL_S and (main["error_m"] or 0) <= GOAL_ERROR_M
    load = os.getloadavg()[0]
    notes = (
        f"Scanner position of a registered scan (`spherelabel.scanner_pose`): goal ≤ {GOAL_S} s "
        f"and ≤ {GOAL_ERROR_M} m on the 1 M-point Riegl scan moved to UTM {UTM.tolist()}, "
        f"yaw {YAW_DEG:g}°, roll {ROLL_DEG:g}°, pitch {PITCH_DEG:g}°: "
        + ("met." if met else "NOT met.")
        + " Estimate = median wall time of the runs after a warm-up (CPU s: process CPU time,"
        f" all threads); load average {load:.1f} on {os.cpu_count()} cores during the run;"
        " the merged plot must be refused."
    )
    write_results(
        "pose",
        {
            "cases": cases,
            "anchors": anchors,
            "goal_s": GOAL_S,
            "goal_error_m": GOAL_ERROR_M,
            "goal_met": met,
            "load_average": load,
            "repeat": repeat,
        },
        table,
        json_path=json_path,
        notes=notes,
    )
    return table
