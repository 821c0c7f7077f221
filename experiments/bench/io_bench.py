"""``spherelabel bench io``: spherelabel.io against the bare libraries it wraps.

Cases: reading the real 1 M-point Riegl LAZ (ours vs ``laspy.read`` + building the same numpy
arrays) and a 0.8 M-point binary PLY of a ``spherelabel.synthetic`` scan (ours vs
``plyfile.PlyData.read`` + arrays), and
writing both (ours, atomic with fsync, vs the library writing straight to the path). Runs of
ours and bare alternate, after one warm-up each; medians and ratios ours/bare. Goal: reads ≤ 1.2×.
"""

from __future__ import annotations

import statistics
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import laspy
import numpy as np
from plyfile import PlyData, PlyElement

from spherelabel.errors import ConfigError, ScanReadError
from spherelabel.io import read_scan, write_scan
from spherelabel.scan import Scan
from spherelabel.schemas import load_schema

from .report import markdown_table, timeit, write_results

GOAL_READ_RATIO = 1.2


SYNTH_STEPS_DEG = (5.0, 2.5, 1.5, 1.0, 0.5, 0.25, 0.2, 0.125)
"""Beam steps that divide both 360° and the 135° zenith span (SynthParams requires it)."""


def synthetic_scan(n: int) -> Scan:
    """``n`` points of a synthetic mangrove scan (spherelabel.synthetic), on the coarsest beam
    grid that gives enough returns, thinned evenly to exactly ``n``."""
    from spherelabel.synthetic import SynthParams, generate_scan

    for step in SYNTH_STEPS_DEG:
        if 360 * 135 / step**2 < n:
            continue
        scan = generate_scan("mangrove", 0, SynthParams(step_v_deg=step, step_h_deg=step))
        if len(scan) >= n:
            return scan.subset(np.linspace(0, len(scan) - 1, n).astype(np.int64))
    raise ConfigError(f"--ply-points {n:,} is more than a synthetic scan gives")


def bare_laz(path: Path) -> dict[str, np.ndarray]:
    """laspy.read and the arrays our reader builds (xyz float64, intensity, classes, returns)."""
    las = laspy.read(path)
    xyz = np.column_stack([np.asarray(las.x), np.asarray(las.y), np.asarray(las.z)])
    arrays = {
        name: np.asarray(las[name]) for name in ("intensity", "classification", "return_number")
    }
    arrays["number_of_returns"] = np.asarray(las.number_of_returns)
    return {"xyz": xyz, **arrays}


def bare_ply(path: Path) -> dict[str, np.ndarray]:
    """plyfile.PlyData.read and in-memory copies of the arrays our reader builds (not views of
    plyfile's memory map: a scan must stay valid when its file changes)."""
    vertex = PlyData.read(str(path))["vertex"]
    names = [p.name for p in vertex.properties if p.name not in ("x", "y", "z")]
    xyz = np.column_stack([vertex["x"], vertex["y"], vertex["z"]]).astype(np.float64)
    return {"xyz": xyz, **{name: np.array(vertex[name]) for name in names}}


def bare_ply_write(scan: Scan, path: Path) -> None:
    """The properties our writer stores for this scan: xyz, intensity, class colours, label,
    fields."""
    assert scan.labels is not None and scan.intensity is not None and scan.schema is not None
    columns = {axis: scan.xyz[:, i] for i, axis in enumerate("xyz")}
    columns["intensity"] = scan.intensity
    rgb = load_schema(scan.schema).palette()[scan.labels]
    columns.update({c: rgb[:, i] for i, c in enumerate(("red", "green", "blue"))})
    columns["label"] = scan.labels
    columns.update(scan.fields)
    table = np.empty(len(scan), dtype=[(k, v.dtype) for k, v in columns.items()])
    for key, values in columns.items():
        table[key] = values
    PlyData([PlyElement.describe(table, "vertex")], byte_order="<").write(str(path))


def bare_laz_write(scan: Scan, path: Path) -> None:
    header = laspy.LasHeader(version="1.4", point_format=6)
    header.scales = np.full(3, 0.001)
    header.offsets = scan.offset
    las = laspy.LasData(header)
    ints = np.round(scan.xyz.astype(np.float64) / 0.001).astype(np.int32)
    las.X, las.Y, las.Z = ints[:, 0], ints[:, 1], ints[:, 2]
    for name, values in scan.fields.items():
        las[name] = values
    las.write(str(path))


def _compare(
    case: str, points: int, ours: Callable[[], object], bare: Callable[[], object], repeat: int
) -> dict[str, Any]:
    ours()
    bare()
    runs_ours, runs_bare = [], []
    for _ in range(repeat):
        runs_bare += timeit(bare, repeat=1)[1]
        runs_ours += timeit(ours, repeat=1)[1]
    median_ours, median_bare = statistics.median(runs_ours), statistics.median(runs_bare)
    return {
        "case": case,
        "points": points,
        "ours_s": median_ours,
        "bare_s": median_bare,
        "ratio": median_ours / median_bare,
        "best_ratio": min(runs_ours) / min(runs_bare),
        "runs_ours_s": runs_ours,
        "runs_bare_s": runs_bare,
    }


def run_io_bench(*, laz: Path, ply_points: int, repeat: int, json_path: Path | None) -> str:
    """Run every case, write JSON + docs/benchmarks.md, return the markdown table."""
    if not laz.is_file():
        raise ScanReadError("benchmark scan not found", path=laz, hint="pass --laz FILE")
    cases = []
    with tempfile.TemporaryDirectory(prefix="spherelabel-bench-io-") as tmp:
        folder = Path(tmp)
        ply = write_scan(synthetic_scan(ply_points), folder / "synthetic.ply")
        laz_scan = read_scan(laz)
        ply_scan = read_scan(ply)
        cases.append(
            _compare(
                "read LAZ (laspy)",
                len(laz_scan),
                lambda: read_scan(laz),
                lambda: bare_laz(laz),
                repeat,
            )
        )
        cases.append(
            _compare(
                "read PLY binary (plyfile)",
                ply_points,
                lambda: read_scan(ply),
                lambda: bare_ply(ply),
                repeat,
            )
        )
        cases.append(
            _compare(
                "write LAZ (laspy)",
                len(laz_scan),
                lambda: write_scan(laz_scan, folder / "ours.laz"),
                lambda: bare_laz_write(laz_scan, folder / "bare.laz"),
                repeat,
            )
        )
        cases.append(
            _compare(
                "write PLY binary (plyfile)",
                ply_points,
                lambda: write_scan(ply_scan, folder / "ours.ply"),
                lambda: bare_ply_write(ply_scan, folder / "bare.ply"),
                repeat,
            )
        )
    rows = [
        [
            c["case"],
            f"{c['points']:,}",
            c["ours_s"],
            c["bare_s"],
            f"{c['ratio']:.2f}×",
            f"{c['best_ratio']:.2f}×",
        ]
        for c in cases
    ]
    headers = ["case", "points", "ours (s, median)", "bare (s, median)", "ours/bare", "best/best"]
    table = markdown_table(headers, rows)
    reads_ok = all(c["ratio"] <= GOAL_READ_RATIO for c in cases if c["case"].startswith("read"))
    notes = (
        f"Median of {repeat} alternating runs after a warm-up. LAZ: `{laz.name}`; PLY: binary, "
        "a synthetic mangrove scan (float32 xyz, intensity, class colours, label, row/column "
        "index). Bare = the library call plus "
        "building the same numpy arrays; our writes are atomic (temp file, fsync, rename). "
        "best/best: fastest run of each (less sensitive to other load on the machine). "
        f"Read goal ≤ {GOAL_READ_RATIO}×: {'met' if reads_ok else 'NOT met'}."
    )
    write_results(
        "io",
        {
            "cases": cases,
            "goal_read_ratio": GOAL_READ_RATIO,
            "read_goal_met": reads_ok,
            "repeat": repeat,
        },
        table,
        json_path=json_path,
        notes=notes,
    )
    return table
