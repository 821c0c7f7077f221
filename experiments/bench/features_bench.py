"""``spherelabel bench features``: the whole of Stage 1 against pgeof, open3d and jakteristics.

Each measurement runs in a fresh subprocess (experiments.bench.features_tasks) so that its peak
memory is its own. The parent prepares the points as .npz files in a scratch folder.

Cases: the real 1 M-point Riegl scan and a 0.8 M-point synthetic scan (``generate_scan``);
scaling at 0.2 M (an azimuth quarter of the synthetic scan: same density), 0.8 M and 3.2 M
(four synthetic scans of different seeds side by side, 60 m apart: same density, 4× the points).
Accuracy: descriptors of a 20 k-point random sample against a brute-force exact neighbourhood
(every point within the radius, the 50 nearest kept, numpy covariance and ``eigh``).
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from spherelabel.scan import Scan

from .features_tasks import MAX_NN, RADIUS, run_task
from .report import markdown_table, write_results

SHARED = Path(__file__).resolve().parents[3] / "shared" / "data"
RIEGL = SHARED / "tls" / "rtls_riegl_vz400i_single_scan.laz"
WORKDIR = Path(tempfile.gettempdir()) / "spherelabel-bench-features"
JAK_SUBSAMPLE = 100_000


# --------------------------------------------------------------------------- inputs (parent)


def _intensity(scan: Scan) -> np.ndarray:
    return np.zeros(len(scan), np.float32) if scan.intensity is None else scan.intensity


def _save(path: Path, xyz: np.ndarray, intensity: np.ndarray | None, grid: dict[str, Any]) -> Path:
    inten = np.zeros(len(xyz), np.float32) if intensity is None else intensity.astype(np.float32)
    np.savez(path, xyz=xyz.astype(np.float32), intensity=inten, grid=json.dumps(grid))
    return path


def _azimuth_crop(xyz: np.ndarray, n: int) -> np.ndarray:
    """Indices of the n points of smallest azimuth: a contiguous sector, density unchanged."""
    phi = np.mod(np.arctan2(xyz[:, 1], xyz[:, 0]), 2 * np.pi)
    return np.sort(np.argsort(phi, kind="stable")[:n])


def prepare(workdir: Path, *, input_file: str | None, points: int | None, scaling: bool) -> dict:
    """Write the cases' .npz files; returns {name: path} (``main`` cases and ``scaling`` ones)."""
    from spherelabel.io import read_scan
    from spherelabel.synthetic import generate_scan

    workdir.mkdir(parents=True, exist_ok=True)
    sources: list[tuple[str, Scan]] = []
    if input_file:
        sources.append((Path(input_file).name, read_scan(input_file)))
    else:
        if RIEGL.is_file():
            sources.append(("riegl (real)", read_scan(RIEGL)))
        sources.append(("synthetic mangrove", generate_scan("mangrove", 0)))
    main: dict[str, Path] = {}
    for number, (label, scan) in enumerate(sources):
        xyz = scan.scanner_xyz()
        keep = _azimuth_crop(xyz, points) if points and points < len(xyz) else np.arange(len(xyz))
        name = f"{label} {len(keep) / 1e6:.2f} M"
        main[name] = _save(
            workdir / f"case{number}.npz", xyz[keep], _intensity(scan)[keep], _grid_for(xyz)
        )
    out: dict[str, dict[str, Path]] = {"main": main, "scaling": {}}
    if scaling and not input_file:
        scans = [generate_scan("mangrove", seed) for seed in range(4)]
        base = scans[0].scanner_xyz()
        quarter = _azimuth_crop(base, len(base) // 4)
        out["scaling"]["0.2 M"] = _save(
            workdir / "s02.npz", base[quarter], _intensity(scans[0])[quarter], {}
        )
        out["scaling"]["0.8 M"] = _save(workdir / "s08.npz", base, _intensity(scans[0]), {})
        shifts = [(0, 0), (60, 0), (0, 60), (60, 60)]
        merged = np.concatenate(
            [
                s.scanner_xyz() + np.array([dx, dy, 0], np.float32)
                for s, (dx, dy) in zip(scans, shifts, strict=True)
            ]
        )
        inten = np.concatenate([_intensity(s) for s in scans])
        out["scaling"]["3.2 M"] = _save(workdir / "s32.npz", merged, inten, {})
    return out


def _grid_for(xyz: np.ndarray) -> dict[str, Any]:
    """A zenith range covering the scan (the default 45–180° cuts scans that look higher)."""
    from spherelabel.projection import angles

    theta, _ = angles(xyz)
    lo = float(np.floor(np.degrees(np.nanmin(theta)) / 5) * 5)
    return {"zenith_min_deg": min(lo, 45.0)}


# --------------------------------------------------------------------------- the run (parent)


def run(
    *,
    input_file: str | None,
    points: int | None,
    json_path: str | None,
    repeat: int = 3,
    scaling: bool = True,
    jak_timeout: float = 240.0,
    workdir: Path = WORKDIR,
    blas_threads: int | None = None,
    log: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Measure every case, write JSON and the tables (docs/benchmarks.md); returns the results.

    ``blas_threads``: OPENBLAS_NUM_THREADS of every worker (None: the environment's).
    """
    load_start = os.getloadavg()
    log("preparing inputs")
    cases = prepare(workdir, input_file=input_file, points=points, scaling=scaling)
    results: dict[str, Any] = {
        "blas_threads": blas_threads or os.environ.get("OPENBLAS_NUM_THREADS", "default"),
        "radius": RADIUS,
        "max_neighbors": MAX_NN,
        "repeat": repeat,
        "cases": {},
    }
    measure = partial(run_task, blas_threads=blas_threads)
    for name, path in cases["main"].items():
        case: dict[str, Any] = {}
        for task in ["stage1", "pgeof", "open3d"]:
            log(f"{name}: {task}")
            case[task] = measure({"task": task, "input": str(path), "repeat": repeat}, timeout=1800)
        log(f"{name}: jakteristics (timeout {jak_timeout:.0f} s)")
        jak = measure({"task": "jakteristics", "input": str(path)}, timeout=jak_timeout)
        if "error" in jak:
            spec = {"task": "jakteristics", "input": str(path), "subsample": JAK_SUBSAMPLE}
            jak = {**jak, "subsample": measure(spec, timeout=jak_timeout)}
        case["jakteristics"] = jak
        log(f"{name}: accuracy")
        case["accuracy"] = measure({"task": "accuracy", "input": str(path)}, timeout=1800)
        results["cases"][name] = case
    results["scaling"] = {}
    for name, path in cases["scaling"].items():
        log(f"scaling {name}")
        spec = {"task": "stage1", "input": str(path), "repeat": repeat}
        results["scaling"][name] = measure(spec, timeout=1800)
    results["load_average"] = {"start": load_start, "end": os.getloadavg()}
    results["numba_threads"] = _numba_threads()
    tables = _tables(results)
    notes = (
        f"Stage 1 = projection + normals/eigen-descriptors (radius {RADIUS} m, the {MAX_NN} "
        "nearest) + build_cube with every stack (IRZ, N3, CAP, PCA, MNF, ICA, …). "
        "Each row is a fresh process: peak = its VmHWM (imports included); wall and CPU "
        "(all threads) times are medians of "
        f"{repeat} runs. Anchors on the same points and neighbourhood in the same run. "
        "Load average "
        f"{load_start[0]:.1f} at the start, {results['load_average']['end'][0]:.1f} at the end "
        f"(the 2 cores are shared: compare ratios, not absolute times). OPENBLAS_NUM_THREADS: "
        f"{results['blas_threads']}. Scaling: 0.2 M = an azimuth "
        "quarter of the 0.8 M synthetic scan, 3.2 M = four synthetic scans (seeds 0–3) 60 m apart."
    )
    write_results("features", results, tables, json_path=json_path, notes=notes)
    return results


def _numba_threads() -> int:
    import numba

    return int(numba.get_num_threads())


def _fmt_parts(times: dict[str, float]) -> str:
    return ", ".join(f"{k} {v:.2f}" for k, v in times.items() if k not in ("total", "cpu"))


METHODS = [
    ("stage1", "spherelabel Stage 1 (all)"),
    ("pgeof", "pgeof radius_search + compute_features"),
    ("open3d", "open3d estimate_covariances + eigh"),
    ("jakteristics", "jakteristics compute_features"),
]
ACCURACY_COLUMNS = [
    f"{d} {s}"
    for d in ("linearity", "planarity", "curvature")
    for s in ("median abs Δ", "share > 0.05")
]


def _speed_rows(name: str, case: dict[str, Any]) -> list[list[object]]:
    pg = case["pgeof"].get("times", {})
    rows: list[list[object]] = []
    for method, label in METHODS:
        r = case[method]
        if "error" in r:
            sub = r.get("subsample", {}).get("times")
            extra = (
                f"; {JAK_SUBSAMPLE:,}-point random subsample: {sub['total']:.2f} s" if sub else ""
            )
            rows.append([name, label, r["error"] + extra, "", "", "", "", ""])
            continue
        t = r["times"]
        rows.append(
            [name, label, t["total"], t["cpu"], _fmt_parts(t), round(r["peak_mb"]),
             _ratio(t["total"], pg.get("total")), _ratio(t["cpu"], pg.get("cpu"))]
        )  # fmt: skip
        if method == "stage1":
            feats = t["features"]
            rows.append(
                [name, "  spherelabel features alone", feats, "", "", "",
                 _ratio(feats, pg.get("total")), ""]
            )  # fmt: skip
    return rows


def _ratio(a: float, b: float | None) -> str:
    return f"{a / b:.2f}" if b else ""


def _tables(results: dict[str, Any]) -> str:
    rows: list[list[object]] = []
    acc_rows: list[list[object]] = []
    for name, case in results["cases"].items():
        rows += _speed_rows(name, case)
        for method, stats in case["accuracy"].get("accuracy", {}).items():
            if isinstance(stats, dict):
                values = [
                    stats[f"{d}_{s}"]
                    for d in ("linearity", "planarity", "curvature")
                    for s in ("median_abs", "share_over_0.05")
                ]
                acc_rows.append([name, method, stats["compared"], *values])
    head = ["case", "method", "wall s", "CPU s", "parts (wall s)", "peak MB", "wall / pgeof"]
    out = [
        markdown_table([*head, "CPU / pgeof"], rows),
        "\nAccuracy against a brute-force exact neighbourhood (random 20 k-point sample):\n",
        markdown_table(["case", "neighbourhood", "points", *ACCURACY_COLUMNS], acc_rows),
    ]
    srows: list[list[object]] = []
    for name, r in results["scaling"].items():
        if "error" in r:
            srows.append([name, r["error"], "", "", "", "", ""])
            continue
        n, t = r["points"], r["times"]
        srows.append(
            [name, n, t["total"], 1e6 * t["total"] / n, 1e6 * t["features"] / n,
             1e6 * t["cpu"] / n, round(r["peak_mb"])]
        )  # fmt: skip
    if srows:
        spreads = []
        for col in (3, 4, 5):
            per_point = [v for row in srows if isinstance(v := row[col], float)]
            spreads.append(max(per_point) / min(per_point) if per_point else float("nan"))
        out += [
            "\nScaling (Stage 1 on synthetic scans; max/min per point: total wall "
            f"{spreads[0]:.2f}, features wall {spreads[1]:.2f}, total CPU {spreads[2]:.2f}):\n",
            markdown_table(
                [
                    "case",
                    "points",
                    "wall s",
                    "µs / point",
                    "features µs / point",
                    "CPU µs / point",
                    "peak MB",
                ],
                srows,
            ),  # fmt: skip
        ]
    return "\n".join(out)
