"""``spherelabel bench project``: what a user waits for — the whole ``spherelabel project`` command.

Every run is a fresh ``spherelabel project FILE --out DIR`` process (interpreter start, imports,
read, scanner pose, projection, features, every stack, previews, writing), timed from outside.
Cases: warm (numba's kernels cached, as after ``make setup`` or an image build), warm without
previews, and cold (an empty ``NUMBA_CACHE_DIR``: a first run where nothing compiled them ahead).
Anchor, same points, same run: pgeof's radius search + descriptors alone, inside a process that
has already read the points (``features_tasks``' ``pgeof`` task) — the compute the command's
features stand against, without any of the command's reading, maps or writing.
"""

from __future__ import annotations

import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from spherelabel.errors import ConfigError

from .features_tasks import run_task
from .report import markdown_table, write_results

SHARED = Path(__file__).resolve().parents[3] / "shared" / "data"
RIEGL = SHARED / "tls" / "rtls_riegl_vz400i_single_scan.laz"


def _project_once(scan: Path, out: Path, extra: list[str], env: dict[str, str]) -> dict[str, float]:
    """Wall and CPU seconds of one whole ``spherelabel project`` process."""
    shutil.rmtree(out, ignore_errors=True)
    before = os.times()
    t0 = time.perf_counter()
    done = subprocess.run(
        [sys.executable, "-m", "app.main", "project", str(scan), "--out", str(out), *extra],
        capture_output=True,
        text=True,
        env=env,
        check=False,
    )
    wall = time.perf_counter() - t0
    after = os.times()
    if done.returncode != 0:
        tail = done.stderr.strip().splitlines()[-1:] or ["failed"]
        raise ConfigError(f"spherelabel project failed: {tail[0]}", path=scan)
    cpu = (after.children_user - before.children_user) + (
        after.children_system - before.children_system
    )
    return {"wall_s": wall, "cpu_s": cpu}


def _median(runs: list[dict[str, float]]) -> dict[str, Any]:
    return {
        "wall_s": statistics.median(r["wall_s"] for r in runs),
        "cpu_s": statistics.median(r["cpu_s"] for r in runs),
        "runs": len(runs),
        "all_wall_s": [round(r["wall_s"], 3) for r in runs],
    }


def _pgeof_anchor(scan: Path, workdir: Path, repeat: int) -> dict[str, Any]:
    """pgeof's search + descriptors on the scan's points (scanner frame), median of ``repeat``."""
    import numpy as np

    from spherelabel.io import read_scan

    points = workdir / "points.npz"
    xyz = read_scan(scan).scanner_xyz().astype(np.float32)
    np.savez(points, xyz=xyz)
    got = run_task({"task": "pgeof", "input": str(points), "repeat": repeat}, timeout=900)
    if "error" in got:
        raise ConfigError(f"the pgeof anchor failed: {got['error']}")
    return {"total_s": got["times"]["total"], "points": got["points"], "times": got["times"]}


def run(
    *,
    scan: Path,
    repeat: int,
    json_path: str | None,
    log: Callable[[str], None],
) -> dict[str, Any]:
    """Run every case (and the anchor) on ``scan``; write the JSON and the benchmarks section."""
    workdir = Path(tempfile.mkdtemp(prefix="spherelabel-bench-project-"))
    try:
        env = dict(os.environ)
        env.pop("NUMBA_CACHE_DIR", None)
        out = workdir / "projected"
        log("warm-up run (compiles numba's kernels if the cache lacks them)")
        _project_once(scan, out, [], env)
        cases: dict[str, dict[str, Any]] = {}
        for name, extra in (("warm", []), ("warm, --no-previews", ["--no-previews"])):
            log(f"{name}: {repeat} run(s)")
            cases[name] = _median([_project_once(scan, out, extra, env) for _ in range(repeat)])
        log("cold: an empty numba cache")
        cold_env = {**env, "NUMBA_CACHE_DIR": str(workdir / "empty-cache")}
        cases["cold (empty numba cache)"] = _median([_project_once(scan, out, [], cold_env)])
        log(f"anchor: pgeof, {repeat} run(s)")
        anchor = _pgeof_anchor(scan, workdir, repeat)
    finally:
        shutil.rmtree(workdir, ignore_errors=True)
    for case in cases.values():
        case["vs_pgeof"] = case["wall_s"] / anchor["total_s"]
    results = {
        "scan": scan.name,
        "points": anchor["points"],
        "cases": cases,
        "anchor": anchor,
        "load_average": os.getloadavg(),
        "cold_vs_warm": cases["cold (empty numba cache)"]["wall_s"] / cases["warm"]["wall_s"],
    }
    rows = [
        [name, f"{c['wall_s']:.2f}", f"{c['cpu_s']:.2f}", c["runs"], f"{c['vs_pgeof']:.2f}×"]
        for name, c in cases.items()
    ]
    anchor_s = f"{anchor['total_s']:.2f}"
    rows.append(["anchor: pgeof search + descriptors", anchor_s, "–", repeat, "1×"])
    table = markdown_table(["case", "wall s (median)", "CPU s", "runs", "wall / pgeof"], rows)
    load = ", ".join(f"{v:.1f}" for v in results["load_average"])
    notes = (
        f"`spherelabel bench project` on {scan.name} ({anchor['points']:,} points): the whole "
        "command in a fresh process each run (imports, read, pose, projection, features, every "
        "stack, previews, writing), against pgeof's radius search + descriptors alone on the "
        f"same points in the same run. Goals: warm < 1× pgeof, without previews ≤ 0.7×, cold ≤ "
        f"2× warm (measured {results['cold_vs_warm']:.2f}×). Load average at the end: {load}."
    )
    write_results("project", results, table, json_path=json_path, notes=notes)
    return results
