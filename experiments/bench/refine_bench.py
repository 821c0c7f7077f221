"""``spherelabel bench refine``: Stage 3 on a ~0.8 M-point synthetic scan, per phase, baselines.

Measured in one run on the same points:
- the paper's back-projection (every point of a pixel gets the pixel's label) vs the
  occlusion-aware one; the anchor, a plain pykdtree k-query + numpy one-hot vote, vs our kNN
  vote at the same k (RefineParams.knn_k), on the same labels, timed in turns (the median of
  ``VOTE_REPEATS`` each, alternating which goes first); Stage 1's per-point features (computed
  once here, as ``spherelabel project`` / ingest do, and reused: not part of the Stage 3 total);
  the forest's
  feature table (Stage 1's columns + the coarse scale on voxel centroids); Random-Forest
  training/prediction, and the forest's accuracy without the coarse scale (its gain);
- per-point accuracy against the synthetic ground truth at each step, starting from the
  ground-truth mask and from a noisy mask (5 % of the valid pixels set to a neighbouring class
  along class boundaries, as a hurried annotator would);
- peak memory: the process's peak RSS after each phase (monotonic, so growth shows the phase);
- the viewer: time for viser's add_point_cloud on a 1 M-point cloud (server side) and until a
  websocket client (no rendering) has received it.
"""

from __future__ import annotations

import resource
import time
from pathlib import Path
from typing import Any

import numpy as np

from spherelabel.backproject import back_project, back_project_naive
from spherelabel.features import FeatureParams, compute_features
from spherelabel.maps import label_mask
from spherelabel.projection import GridParams, project
from spherelabel.refine import RefineParams, knn_vote, point_features, refine, rf_relabel
from spherelabel.scan import UNLABELLED

from .report import markdown_table, write_results


def noisy_mask(mask: np.ndarray, fraction: float, seed: int, *, void: int | None = 0) -> np.ndarray:
    """A copy of (H, W) uint8 ``mask`` with ``fraction`` of its labelled pixels set to the class
    of a 4-neighbour of another class (azimuth wraps), picked along class boundaries; when the
    boundary is too short, the band grows inward for up to 5 rounds."""
    rng = np.random.default_rng(seed)
    out = mask.copy()
    labelled = (mask != UNLABELLED) & (mask != void if void is not None else True)
    target = int(round(fraction * np.count_nonzero(labelled)))
    flipped = np.zeros(mask.shape, dtype=bool)
    for _ in range(5):
        left = target - int(flipped.sum())
        if left <= 0:
            break
        cand = np.full(mask.shape, UNLABELLED, dtype=np.uint8)
        for shift, axis in ((1, 0), (-1, 0), (1, 1), (-1, 1)):
            nb = np.roll(out, shift, axis=axis)
            ok = np.roll(labelled, shift, axis=axis)
            if axis == 0:  # rows do not wrap
                edge = 0 if shift == 1 else -1
                ok[edge] = False
            take = labelled & ~flipped & ok & (nb != out) & (cand == UNLABELLED)
            cand[take] = nb[take]
        pool = np.flatnonzero(cand != UNLABELLED)
        pick = rng.choice(pool, size=min(left, len(pool)), replace=False) if len(pool) else pool
        out.flat[pick] = cand.flat[pick]
        flipped.flat[pick] = True
    return out


def _peak_rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


VOTE_REPEATS = 3
"""Timings of the anchor and of our vote, each (the machine is shared: the median is reported)."""


def _plain_knn_vote(xyz: np.ndarray, labels: np.ndarray, k: int) -> np.ndarray:
    """The anchor: pykdtree k-query in the given order, numpy one-hot vote over the classes present
    (self included among the k; what one would write with pykdtree + numpy)."""
    from pykdtree.kdtree import KDTree

    _, idx = KDTree(xyz).query(xyz, k=k)
    nl = labels[idx]
    classes = np.unique(labels[labels != UNLABELLED])
    counts = np.stack([np.count_nonzero(nl == c, axis=1) for c in classes], 1)
    return classes[counts.argmax(axis=1)]


def _vote_vs_anchor(
    xyz: np.ndarray, labels: np.ndarray, params: RefineParams
) -> tuple[list[float], list[float]]:
    """Seconds of the anchor and of ``knn_vote`` at ``params.knn_k``, ``VOTE_REPEATS`` times each
    in turns (who goes first alternates, so a load change hits both alike)."""
    anchor: list[float] = []
    ours: list[float] = []
    runs = (
        (anchor, lambda: _plain_knn_vote(xyz, labels, params.knn_k)),
        (ours, lambda: knn_vote(xyz, labels, params)),
    )
    for rep in range(VOTE_REPEATS):
        for times, fn in runs if rep % 2 == 0 else runs[::-1]:
            t0 = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t0)
    return anchor, ours


def _viewer_load(points: int, seed: int) -> dict[str, float]:
    """Seconds viser takes to accept a cloud of ``points`` points, and until a websocket client
    (Python, no rendering) has received it over loopback."""
    import socket
    import threading

    import viser
    from websockets.sync.client import connect
    from websockets.typing import Subprotocol

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server = viser.ViserServer(host="127.0.0.1", port=port, verbose=False)
    arrived: list[float] = []
    big = points * 3 * 2  # float16 xyz alone
    protocol = Subprotocol(f"viser-v{viser.__version__}")  # viser rejects other versions
    ws = connect(f"ws://127.0.0.1:{port}", subprotocols=[protocol], max_size=None)

    def listen() -> None:
        try:
            for message in ws:
                if len(message) >= big:
                    arrived.append(time.perf_counter())
                    return
        except Exception:  # the connection closes with the server
            return

    reader = threading.Thread(target=listen, daemon=True)
    reader.start()
    try:
        rng = np.random.default_rng(seed)
        xyz = rng.normal(size=(points, 3)).astype(np.float32) * 10
        rgb = rng.integers(0, 255, (points, 3), dtype=np.uint8)
        time.sleep(0.5)  # let the client finish its handshake
        t0 = time.perf_counter()
        handle = server.scene.add_point_cloud("/bench", points=xyz, colors=rgb, point_size=0.02)
        add_s = time.perf_counter() - t0
        assert len(handle.points) == points
        reader.join(timeout=120)
        received_s = arrived[0] - t0 if arrived else float("nan")
        t0 = time.perf_counter()
        handle.colors = rgb[::-1].copy()
        recolor_s = time.perf_counter() - t0
    finally:
        ws.close()
        server.stop()
    return {"add_point_cloud_s": add_s, "client_received_s": received_s, "recolor_s": recolor_s}


def _accuracy(labels: np.ndarray, truth: np.ndarray) -> float:
    return float(np.mean(labels == truth))


def run(
    *, json_path: str | Path | None, points: int, viewer_points: int, seed: int
) -> dict[str, Any]:
    """Run the benchmark, write JSON + the docs/benchmarks.md section, return the results."""
    import os

    from spherelabel.synthetic import SynthParams, generate_scan

    load_before = os.getloadavg()[0]

    # beams finer than the 0.25° grid: ~0.8 M returns at the default 0.25° × 0.225° sweep
    scale = float(np.sqrt(800_000 / max(points, 1)))
    synth = (
        SynthParams(step_v_deg=0.25 * scale, step_h_deg=0.225 * scale)
        if scale != 1.0
        else SynthParams()
    )
    t0 = time.perf_counter()
    scan = generate_scan("mangrove", seed, synth)
    gen_s = time.perf_counter() - t0
    assert scan.labels is not None
    xyz, truth = scan.scanner_xyz(), scan.labels
    n = len(xyz)
    grid = GridParams()
    timings: dict[str, float] = {"synthetic_scan": gen_s}
    t0 = time.perf_counter()
    proj = project(xyz, grid)
    timings["projection"] = time.perf_counter() - t0
    rss: dict[str, float] = {"after projection": _peak_rss_mib()}
    gt_mask = label_mask(proj, truth)
    noisy = noisy_mask(gt_mask, 0.05, seed)
    params = RefineParams()
    t0, c0 = time.perf_counter(), time.process_time()
    stage1 = compute_features(xyz, FeatureParams())
    timings["stage1 features"] = time.perf_counter() - t0
    cpu: dict[str, float] = {"stage1 features": time.process_time() - c0}
    t0, c0 = time.perf_counter(), time.process_time()
    feats = point_features(
        xyz,
        scan.intensity,
        stage1,
        coarse_radius_m=params.coarse_radius_m,
        coarse_voxel_m=params.coarse_voxel_m,
    )
    timings["forest features"] = time.perf_counter() - t0
    cpu["forest features"] = time.process_time() - c0
    fine_cols = [i for i, name in enumerate(feats[1]) if "@" not in name]
    fine_table = np.ascontiguousarray(feats[0][:, fine_cols])
    rss["after features"] = _peak_rss_mib()

    rows: list[list[object]] = []
    accuracy: dict[str, dict[str, float]] = {}
    phases: dict[str, dict[str, float]] = {}
    gt_labels = None
    for name, mask in (("ground-truth mask", gt_mask), ("noisy mask (5 % boundary flips)", noisy)):
        t0 = time.perf_counter()
        naive = back_project_naive(mask, proj)
        naive_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        bp = back_project(mask, proj, xyz)
        bp_s = time.perf_counter() - t0
        gt_labels = bp.labels if gt_labels is None else gt_labels
        c0 = time.process_time()
        ref = refine(xyz, bp.labels, params, features=feats)
        cpu[f"kNN + RF, {name}"] = time.process_time() - c0
        fine_only, _ = rf_relabel(
            fine_table, bp.labels, ref.core, ref.suspect, ref.knn, params, {}, []
        )
        accuracy[name] = {
            "naive_backprojection": _accuracy(naive, truth),
            "occlusion_aware": _accuracy(bp.labels, truth),
            "knn_vote": _accuracy(ref.knn, truth),
            "knn_rf_stage1_scale_only": _accuracy(fine_only, truth),
            "knn_rf": _accuracy(ref.labels, truth),
        }
        phases[name] = {"naive_backprojection": naive_s, "backprojection": bp_s, **ref.timings}
        rss[f"after refine, {name}"] = _peak_rss_mib()
        acc = accuracy[name]
        rows.append(
            [
                name,
                f"{acc['naive_backprojection']:.4f}",
                f"{acc['occlusion_aware']:.4f}",
                f"{acc['knn_vote']:.4f}",
                f"{acc['knn_rf_stage1_scale_only']:.4f}",
                f"{acc['knn_rf']:.4f}",
                f"{acc['knn_rf'] - acc['naive_backprojection']:+.4f}",
            ]
        )

    assert gt_labels is not None
    load_vote = os.getloadavg()[0]
    anchor_runs, vote_runs = _vote_vs_anchor(xyz, gt_labels, params)
    anchor_s, vote_s = float(np.median(anchor_runs)), float(np.median(vote_runs))
    viewer = _viewer_load(viewer_points, seed)
    gt_phase = phases["ground-truth mask"]
    stage3_s = (
        gt_phase["backprojection"]
        + gt_phase["knn"]
        + timings["forest features"]
        + gt_phase.get("rf_train", 0.0)
        + gt_phase.get("rf_predict", 0.0)
    )
    results: dict[str, Any] = {
        "points": n,
        "grid": list(grid.shape),
        "timings_s": timings,
        "cpu_s": cpu,
        "load_average_1min_before": load_before,
        "phases_s": phases,
        "stage3_s": stage3_s,
        "stage3_s_with_stage1_features": stage3_s + timings["stage1 features"],
        "vote_vs_anchor": {
            "k": params.knn_k,
            "anchor_pykdtree_numpy_vote_s": anchor_s,
            "knn_vote_s": vote_s,
            "ratio": vote_s / anchor_s,
            "anchor_runs_s": anchor_runs,
            "knn_vote_runs_s": vote_runs,
            "load_average_1min_before": load_vote,
        },
        "accuracy": accuracy,
        "viewer": {"points": viewer_points, **viewer},
        "peak_rss_mib": _peak_rss_mib(),
        "peak_rss_by_phase_mib": rss,
        "params": params.model_dump(),
    }
    timing_rows = [
        ["synthetic scan generation", f"{gen_s:.2f}", ""],
        ["projection (0.25°)", f"{timings['projection']:.2f}", ""],
        ["naive back-projection (paper)", f"{gt_phase['naive_backprojection']:.3f}", "baseline"],
        ["occlusion-aware back-projection", f"{gt_phase['backprojection']:.2f}", "incl. kNN fill"],
        [
            f"anchor: pykdtree k={params.knn_k} + numpy one-hot vote",
            f"{anchor_s:.2f}",
            f"baseline; median of {VOTE_REPEATS}",
        ],
        [
            f"kNN vote k={params.knn_k} (Morton-sorted, numba count)",
            f"{vote_s:.2f}",
            f"{vote_s / anchor_s:.2f}× anchor; median of {VOTE_REPEATS}, in turns",
        ],
        ["kNN vote inside refine (GT mask)", f"{gt_phase['knn']:.2f}", "the run's Stage 3"],
        [
            "Stage 1 features, r = 0.06 m (reused)",
            f"{timings['stage1 features']:.2f}",
            "computed by project/ingest; not in the total",
        ],
        [
            f"forest features (+ r = {params.coarse_radius_m:g} m on "
            f"{params.coarse_voxel_m:g} m voxels)",
            f"{timings['forest features']:.2f}",
            "shared by both masks",
        ],
        ["RF train (≤20k/class)", f"{gt_phase.get('rf_train', 0.0):.2f}", ""],
        ["RF predict (suspects)", f"{gt_phase.get('rf_predict', 0.0):.2f}", ""],
        [
            "Stage 3 total (bp + kNN + forest features + RF)",
            f"{stage3_s:.2f}",
            "goal ≤ 30 s",
        ],
        [
            f"viewer add_point_cloud, {viewer_points:,} pts",
            f"{viewer['add_point_cloud_s']:.3f}",
            "server side",
        ],
        [
            f"viewer: a websocket client has the {viewer_points:,} pts",
            f"{viewer['client_received_s']:.3f}",
            "loopback, no rendering",
        ],
        [f"viewer recolour, {viewer_points:,} pts", f"{viewer['recolor_s']:.3f}", "server side"],
    ]
    table = (
        markdown_table(["phase", "seconds", "note"], timing_rows)
        + "\n\nPer-point accuracy against the synthetic ground truth:\n\n"
        + markdown_table(
            [
                "start",
                "paper's back-projection",
                "occlusion-aware",
                "+ kNN vote",
                "+ RF (Stage 1 scale only)",
                "+ RF (+ coarse scale)",
                "gain",
            ],
            rows,
        )
    )
    notes = (
        f"Synthetic mangrove scan, seed {seed}: {n:,} points on the "
        f"{grid.shape[0]}×{grid.shape[1]} grid; peak RSS {results['peak_rss_mib']:.0f} MiB. "
        f"RefineParams defaults (k = 50, vote 0.8, RF {params.rf_trees} trees, confidence "
        f"{params.rf_confidence}, n_jobs {params.rf_n_jobs}). Load average before the run "
        f"{load_before:.1f} on {os.cpu_count()} cores (a shared machine: wall times inflate with "
        f"load; CPU seconds of kNN + RF: {cpu['kNN + RF, ground-truth mask']:.1f} from the GT "
        f"mask, forest features {cpu['forest features']:.1f}, Stage 1 features "
        f"{cpu['stage1 features']:.1f}). The anchor and our vote run on the same labels (the "
        f"GT mask's back-projection) at k = {params.knn_k}; our vote excludes the point itself "
        f"(k others: a k + 1 query), the anchor counts it among its k; 1-min load before them "
        f"{load_vote:.1f}; each run (s): anchor "
        f"{', '.join(f'{t:.2f}' for t in anchor_runs)}, ours "
        f"{', '.join(f'{t:.2f}' for t in vote_runs)}. "
        '"Stage 1 scale only" is the same forest trained '
        "without the coarse-scale columns (the coarse scale's accuracy gain)."
    )
    write_results("refine", results, table, json_path=json_path, notes=notes)
    print(table)
    return results
