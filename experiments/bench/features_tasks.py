"""Workers of ``spherelabel bench features``, each run in a fresh interpreter.

``python -m experiments.bench.features_tasks SPEC_JSON`` loads the points of SPEC's .npz, runs
one task (Stage 1, an anchor library, or the accuracy check) ``repeat`` times and prints one JSON
line: median wall and CPU times, and the peak resident memory (VmHWM: every numpy/numba/C
allocation, not only Python's) before and after the timed runs.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np

RADIUS = 0.06
MAX_NN = 50


def _peak_mb() -> float:
    """Peak resident memory of this process (MB): VmHWM, which starts afresh at exec, unlike
    ru_maxrss, which a child inherits from the parent that forked it."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _timed(fn: Callable[..., dict[str, float]], *args: Any) -> dict[str, float]:
    """fn's wall times plus the CPU time of the whole call (all threads): on a shared machine
    wall time depends on the load, CPU time much less."""
    start = time.process_time()
    out = fn(*args)
    out["cpu"] = time.process_time() - start
    return out


def _stage1(xyz: np.ndarray, intensity: np.ndarray, grid_kw: dict[str, Any]) -> dict[str, float]:
    from spherelabel.features import FeatureParams, compute_features
    from spherelabel.maps import MapParams, build_cube
    from spherelabel.projection import GridParams, project
    from spherelabel.scan import Scan

    scan = Scan(xyz=xyz, intensity=intensity)
    t0 = time.perf_counter()
    local = scan.scanner_xyz()
    ts = time.perf_counter()
    proj = project(local, GridParams(**grid_kw))
    t1 = time.perf_counter()
    params = FeatureParams(radius=RADIUS, max_neighbors=MAX_NN)
    feats = compute_features(local, params)
    t2 = time.perf_counter()
    build_cube(scan, proj, feats, params=MapParams(), feature_params=params)
    t3 = time.perf_counter()
    return {
        "scanner_xyz": ts - t0,
        "projection": t1 - ts,
        "features": t2 - t1,
        "maps": t3 - t2,
        "total": t3 - t0,
    }


def _pgeof(xyz: np.ndarray) -> dict[str, float]:
    import pgeof

    t0 = time.perf_counter()
    nn, _ = pgeof.radius_search(xyz, xyz, RADIUS, MAX_NN)
    t1 = time.perf_counter()
    counts = (nn >= 0).sum(axis=1)
    ptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.uint32)
    pgeof.compute_features(xyz, nn[nn >= 0].astype(np.uint32), ptr, k_min=1)
    t2 = time.perf_counter()
    return {"search": t1 - t0, "descriptors": t2 - t1, "total": t2 - t0}


def _open3d(xyz: np.ndarray) -> dict[str, float]:
    import open3d as o3d

    t0 = time.perf_counter()
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz.astype(np.float64)))
    pcd.estimate_covariances(o3d.geometry.KDTreeSearchParamHybrid(radius=RADIUS, max_nn=MAX_NN))
    cov = np.asarray(pcd.covariances)
    t1 = time.perf_counter()
    np.linalg.eigh(cov)
    t2 = time.perf_counter()
    return {"covariances": t1 - t0, "eigh": t2 - t1, "total": t2 - t0}


def _jakteristics(xyz: np.ndarray) -> dict[str, float]:
    import jakteristics

    t0 = time.perf_counter()
    jakteristics.compute_features(
        xyz.astype(np.float64),
        RADIUS,
        max_k_neighbors=MAX_NN,
        feature_names=["linearity", "planarity", "surface_variation", "nx", "ny", "nz"],
    )
    return {"total": time.perf_counter() - t0}


def _descriptors(eig: np.ndarray) -> np.ndarray:
    """(M, 3) linearity, planarity, curvature of ascending eigenvalues."""
    l1, l2, l3 = (eig[:, i].astype(np.float64) for i in range(3))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.stack([(l3 - l2) / l3, (l2 - l1) / l3, l1 / (l1 + l2 + l3)], axis=1)


def _reference(xyz: np.ndarray, sample: np.ndarray) -> np.ndarray:
    """Eigenvalues of the exact neighbourhoods of ``sample``: every point within RADIUS sorted by
    (float64 distance, index), the MAX_NN nearest kept; NaN below 3 neighbours."""
    from scipy.spatial import cKDTree

    tree = cKDTree(xyz)
    out = np.full((len(sample), 3), np.nan)
    balls = tree.query_ball_point(xyz[sample], RADIUS * 1.001, workers=-1)
    for row, (q, cand) in enumerate(zip(sample, balls, strict=True)):
        cand = np.asarray(cand, dtype=np.int64)
        d2 = ((xyz[cand].astype(np.float64) - xyz[q].astype(np.float64)) ** 2).sum(axis=1)
        order = np.lexsort((cand, d2))
        cand = cand[order][d2[order] <= RADIUS**2][:MAX_NN]
        if len(cand) >= 3:
            out[row] = np.linalg.eigvalsh(np.cov(xyz[cand].astype(np.float64).T, ddof=1))
    return out


def _median(values: np.ndarray) -> float:
    return float(np.median(values))


def _share_off(values: np.ndarray) -> float:
    return float((values > 0.05).mean())


def _accuracy(xyz: np.ndarray, n_sample: int = 20_000) -> dict[str, Any]:
    import open3d as o3d
    import pgeof

    from spherelabel.features import FeatureParams, compute_features

    sample = np.sort(
        np.random.default_rng(0).choice(len(xyz), min(n_sample, len(xyz)), replace=False)
    )
    ref = _descriptors(_reference(xyz, sample))
    ours = compute_features(xyz, FeatureParams(radius=RADIUS, max_neighbors=MAX_NN))
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz.astype(np.float64)))
    pcd.estimate_covariances(o3d.geometry.KDTreeSearchParamHybrid(radius=RADIUS, max_nn=MAX_NN))
    o3d_eig = np.linalg.eigvalsh(np.asarray(pcd.covariances)[sample])
    nn, _ = pgeof.radius_search(xyz, xyz[sample], RADIUS, MAX_NN)
    pg_eig = np.full((len(sample), 3), np.nan)
    for row, idx in enumerate(nn):
        idx = idx[idx >= 0]
        if len(idx) >= 3:
            pg_eig[row] = np.linalg.eigvalsh(np.cov(xyz[idx].astype(np.float64).T, ddof=1))
    result: dict[str, Any] = {"sample": len(sample)}
    for name, eig in [
        ("spherelabel", ours.eigenvalues[sample]),
        ("open3d (hybrid search)", o3d_eig),
        ("pgeof (radius_search neighbours)", pg_eig),
    ]:
        got = _descriptors(eig)
        both = np.isfinite(ref).all(axis=1) & np.isfinite(got).all(axis=1)
        diff = np.abs(got[both] - ref[both])
        result[name] = {
            "compared": int(both.sum()),
            **{
                f"{d}_{stat}": float(fn(diff[:, i]))
                for i, d in enumerate(["linearity", "planarity", "curvature"])
                for stat, fn in [("median_abs", _median), ("share_over_0.05", _share_off)]
            },
        }
    return result


TASKS: dict[str, Callable[..., dict[str, float]]] = {
    "stage1": _stage1,
    "pgeof": _pgeof,
    "open3d": _open3d,
    "jakteristics": _jakteristics,
}


def worker(spec: dict[str, Any]) -> dict[str, Any]:
    """Run one task in this (fresh) process; returns median times and the peak memory."""
    data = np.load(spec["input"])
    xyz = np.ascontiguousarray(data["xyz"])
    if spec.get("subsample"):
        xyz = xyz[np.random.default_rng(0).choice(len(xyz), spec["subsample"], replace=False)]
    if spec["task"] == "accuracy":
        return {"accuracy": _accuracy(xyz), "peak_mb": _peak_mb()}
    fn = TASKS[spec["task"]]
    args: tuple[Any, ...] = (xyz,)
    if spec["task"] == "stage1":
        intensity, grid = data["intensity"], json.loads(str(data["grid"]))
        args = (xyz, intensity, grid)
        fn(xyz[:5000], intensity[:5000], grid)  # loads numba's cached kernels: not timed
    base_mb = _peak_mb()
    runs = [_timed(fn, *args) for _ in range(spec.get("repeat", 1))]
    medians = {key: statistics.median(r[key] for r in runs) for key in runs[0]}
    return {
        "times": medians,
        "runs": len(runs),
        "base_mb": base_mb,
        "peak_mb": _peak_mb(),
        "points": len(xyz),
    }


def run_task(
    spec: dict[str, Any], *, timeout: float, blas_threads: int | None = None
) -> dict[str, Any]:
    """``worker(spec)`` in a fresh interpreter; {'error': ...} on failure or timeout.

    ``blas_threads`` sets OPENBLAS_NUM_THREADS for it (numpy's matrix products; numba's own
    threads are unaffected).
    """
    cmd = [sys.executable, "-m", "experiments.bench.features_tasks", json.dumps(spec)]
    env = dict(os.environ)
    if blas_threads:
        env["OPENBLAS_NUM_THREADS"] = str(blas_threads)
    try:
        done = subprocess.run(
            cmd, capture_output=True, text=True, timeout=timeout, check=False, env=env
        )
    except subprocess.TimeoutExpired:
        return {"error": f"timeout after {timeout:.0f} s"}
    if done.returncode != 0:
        return {"error": done.stderr.strip().splitlines()[-1] if done.stderr.strip() else "failed"}
    return dict(json.loads(done.stdout.strip().splitlines()[-1]))


if __name__ == "__main__":
    print(json.dumps(worker(json.loads(sys.argv[1])), default=float))
