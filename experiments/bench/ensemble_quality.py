"""``spherelabel bench ensemble-quality``: what the demo-size ensemble learns on CPU.

Synthetic mangrove scans (``spherelabel.synthetic``): train on 8, validate on 2, test on 4.
Real SemanticKITTI frames (../shared/data/semantickitti): train on frame 0, test on frame 1, on a
grid that matches the rotating scanner (0.4° vertical × 0.2° horizontal, zenith 85–120°).
Scans are projected, featurised and mapped in memory with the core pipeline (projection, features,
maps). Reported: test mIoU without Void, per-class IoU, AUPRC of mutual information and of entropy
against the error mask, per member and for the ensemble, and the time each step took. The anchor
is a constant predictor (the training set's most frequent class), measured on the same test pixels.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from contracts.members import DEFAULT_MEMBERS
from models.registry import parse_member_list

if TYPE_CHECKING:
    import numpy as np

KITTI_DIR = Path(__file__).resolve().parents[2] / "shared" / "data" / "semantickitti"


def register_bench(bench_subparsers: Any) -> None:
    p = bench_subparsers.add_parser(
        "ensemble-quality",
        help="train/test the demo ensemble on synthetic mangrove scans and SemanticKITTI",
        description=__doc__.splitlines()[0] if __doc__ else None,
    )
    p.add_argument("--json", type=Path, metavar="FILE", help="write results as JSON")
    p.add_argument("--dataset", default="synthetic,kitti", help="synthetic, kitti or both")
    p.add_argument("--members", default=",".join(DEFAULT_MEMBERS), metavar="A,B,C")
    p.add_argument("--stack", default="IRZ_N3", help="feature stack")
    p.add_argument("--threads", type=int, default=1, help="torch threads per process (1)")
    p.add_argument(
        "--jobs",
        type=int,
        help="members trained at once, one process each (default: all of them, so each member "
        "gets the whole time budget; with fewer, the last ones get what is left)",
    )
    p.add_argument("--epochs", type=int, default=25)
    p.add_argument(
        "--budget-s",
        type=float,
        default=1000.0,
        help="wall-clock budget of the synthetic training phase: no epoch starts after it",
    )
    p.add_argument("--patience", type=int, default=5)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--step", type=float, default=0.5, help="synthetic grid step (degrees)")
    p.add_argument("--scans", default="8,2,4", help="synthetic train,val,test scan counts")
    p.add_argument("--kitti-epochs", type=int, default=40)
    p.add_argument("--kitti-budget-s", type=float, default=240.0)
    p.add_argument("--kitti-dir", type=Path, default=KITTI_DIR)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--previous", type=Path, metavar="FILE", help="an earlier --json of this bench to compare"
    )
    p.add_argument("--doc", type=Path, help="markdown file to append to (docs/benchmarks.md)")
    p.set_defaults(func=run)


def project_scan(scan: Any, grid: Any, stack: str, feature_params: Any) -> Any:
    """A ScanSample of ``scan`` on ``grid``: the core pipeline in memory (no files)."""
    from models.dataset import sample_from_cube
    from spherelabel.features import compute_features
    from spherelabel.maps import build_cube, label_mask
    from spherelabel.projection import project

    xyz = scan.scanner_xyz()
    projection = project(xyz, grid)
    features = compute_features(xyz, feature_params)
    cube = build_cube(scan, projection, features, [stack])
    labels = None if scan.labels is None else label_mask(projection, scan.labels)
    sample = sample_from_cube(scan.name, cube, labels)
    return sample


def _evaluate(stats: list[Any], samples: list[Any], schema: Any, baseline: int) -> dict[str, Any]:
    """Pooled test scores of the ensemble, of each member and of the constant predictor."""
    import numpy as np

    from spherelabel import metrics

    k, void = schema.num_classes, schema.void
    keep = [s.void.__invert__() & (s.labels != 255) for s in samples]
    cms: dict[str, np.ndarray] = {}

    def add(key: str, pred: np.ndarray, s: Any, mask: np.ndarray) -> None:
        cm = metrics.confusion_matrix(pred, s.labels, k, mask=mask)
        cms[key] = cms.get(key, 0) + cm

    errors, mi, ent = [], [], []
    for st, s, m in zip(stats, samples, keep, strict=True):
        add("ensemble", st.pseudo_label, s, m)
        for j, labels in enumerate(st.member_labels):
            add(f"member_{j}", labels, s, m)
        add("constant", np.full_like(s.labels, baseline), s, m)
        err, _ = metrics.error_mask(st.pseudo_label, s.labels)
        errors.append(err[m])
        mi.append(st.mutual_info[m])
        ent.append(st.entropy[m])
    err_all = np.concatenate(errors)
    out: dict[str, Any] = {}
    for key, cm in cms.items():
        iou = metrics.iou(cm)
        out[key] = {
            "miou_no_void": metrics.miou(cm, include_void=False, void_class=void),
            "oacc": metrics.oacc(cm),
            "iou": {
                n: (None if np.isnan(v) else float(v))
                for n, v in zip(schema.names, iou, strict=True)
            },
        }
    out["ensemble"]["auprc_mi"] = metrics.auprc(np.concatenate(mi), err_all)
    out["ensemble"]["auprc_entropy"] = metrics.auprc(np.concatenate(ent), err_all)
    out["ensemble"]["error_rate"] = float(err_all.mean())
    return out


def _train_one(
    name: str,
    train: list[Any],
    val: list[Any],
    schema_name: str,
    stack: str,
    params: dict[str, Any],
    deadline: float,
    threads: int,
    out: str,
    label: str,
) -> dict[str, Any]:
    """One member in a worker process: trained until early stopping, ``epochs`` or the bench's
    wall-clock ``deadline`` (time.time()), its best checkpoint written to ``out``."""
    import torch

    from models.train import TrainParams, train_member
    from spherelabel.schemas import load_schema

    torch.set_num_threads(threads)
    t0 = time.perf_counter()
    budget = max(deadline - time.time(), 1.0)

    def show(e: Any) -> None:
        text = f"{label} {name} epoch {e.epoch}: loss {e.train_loss:.4f}, score {e.score:.4f}"
        print(f"bench ensemble-quality: {text} ({e.seconds:.0f} s)", file=sys.stderr, flush=True)

    r = train_member(
        name,
        train,
        val,
        schema=load_schema(schema_name),
        stack=stack,
        params=TrainParams(**params, time_budget_s=budget),
        on_epoch=show,
        out=out,
    )
    return {
        "train_s": time.perf_counter() - t0,
        "epochs": len(r.history),
        "best_epoch": r.best_epoch,
        "budget_s": round(budget, 1),
    }


def _train_members(
    label: str,
    train: list[Any],
    val: list[Any],
    *,
    schema: Any,
    args: argparse.Namespace,
    epochs: int,
    tiles: Any,
    budget_s: float,
) -> tuple[list[Any], dict[str, Any], float]:
    """Members trained ``args.jobs`` (default all) at a time in spawned processes of
    ``args.threads`` torch threads each (members are independent); (loaded members, timings,
    wall seconds). Three one-thread processes share two cores without the slowdown a
    multi-threaded torch suffers under contention, and none waits for a free slot while the
    budget runs out."""
    import multiprocessing
    import tempfile
    from concurrent.futures import ProcessPoolExecutor

    from models.checkpoint import load_checkpoint

    names = parse_member_list(args.members)
    params = {
        "epochs": epochs,
        "patience": args.patience,
        "lr": args.lr,
        "tiles": tiles,
        "seed": args.seed,
        "device": "cpu",
    }
    t0 = time.perf_counter()
    deadline = time.time() + budget_s
    with tempfile.TemporaryDirectory() as tmp:
        outs = [str(Path(tmp) / f"{n}.pt") for n in names]
        jobs = args.jobs or len(names)
        pool = ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("spawn"))
        with pool:
            futures = [
                pool.submit(
                    _train_one,
                    n,
                    train,
                    val,
                    schema.name,
                    args.stack,
                    params,
                    deadline,
                    args.threads,
                    out,
                    label,
                )
                for n, out in zip(names, outs, strict=True)
            ]
            timing = {n: f.result() for n, f in zip(names, futures, strict=True)}
        members = [load_checkpoint(out) for out in outs]
    return members, timing, time.perf_counter() - t0


def _experiment(
    name: str,
    train: list[Any],
    val: list[Any],
    test: list[Any],
    *,
    schema: Any,
    args: argparse.Namespace,
    epochs: int,
    tiles: Any,
    budget_s: float,
) -> dict[str, Any]:
    import numpy as np
    import torch

    from models.infer import predict_sample

    names = parse_member_list(args.members)
    members, timing, train_wall = _train_members(
        name, train, val, schema=schema, args=args, epochs=epochs, tiles=tiles, budget_s=budget_s
    )
    t0 = time.perf_counter()
    stats = [predict_sample(members, s, device=torch.device("cpu")) for s in test]
    predict_s = (time.perf_counter() - t0) / len(test)
    counts = np.zeros(256, dtype=np.int64)
    for s in train:
        counts += np.bincount(s.labels[~s.void & (s.labels != 255)], minlength=256)
    counts[schema.void] = 0
    scores = _evaluate(stats, test, schema, int(np.argmax(counts)))
    for j, n in enumerate(names):
        scores[n] = scores.pop(f"member_{j}")
    grid = train[0].shape
    return {
        "dataset": name,
        "grid": list(grid),
        "train": [s.name for s in train],
        "val": [s.name for s in val],
        "test": [s.name for s in test],
        "members": timing,
        "train_wall_s": train_wall,
        "predict_s_per_scan": predict_s,
        "scores": scores,
    }


def _synthetic(args: argparse.Namespace) -> dict[str, Any]:
    from models.tiling import TileParams
    from spherelabel.features import FeatureParams
    from spherelabel.projection import GridParams
    from spherelabel.schemas import load_schema
    from spherelabel.synthetic import SynthParams, generate_scan

    n_train, n_val, n_test = (int(v) for v in args.scans.split(","))
    grid = GridParams.parse({"step_v_deg": args.step, "step_h_deg": args.step}, source="--step")
    # beams ~10 % denser than pixels in azimuth: about 1.1 returns per pixel, as a real TLS
    beams = math.ceil(grid.shape[1] * 1.1)
    synth = SynthParams.model_validate({"step_v_deg": args.step, "step_h_deg": 360.0 / beams})
    t0 = time.perf_counter()
    samples = [
        project_scan(
            generate_scan("mangrove", args.seed + i, synth),
            grid,
            args.stack,
            FeatureParams.model_validate({"adaptive": True}),
        )
        for i in range(n_train + n_val + n_test)
    ]
    prep = time.perf_counter() - t0
    train, val = samples[:n_train], samples[n_train : n_train + n_val]
    test = samples[n_train + n_val :]
    res = _experiment(
        "synthetic mangrove",
        train,
        val,
        test,
        schema=load_schema("mangrove3d"),
        args=args,
        epochs=args.epochs,
        tiles=TileParams(),
        budget_s=args.budget_s,
    )
    res["prepare_s"] = prep
    return res


def _kitti(args: argparse.Namespace) -> dict[str, Any]:
    from models.tiling import TileParams
    from spherelabel.errors import SphereLabelError
    from spherelabel.features import FeatureParams
    from spherelabel.io import read_scan
    from spherelabel.projection import GridParams
    from spherelabel.schemas import load_schema

    files = [args.kitti_dir / f"00000{i}.bin" for i in (0, 1)]
    missing = [str(f) for f in files if not f.is_file() or not f.with_suffix(".label").is_file()]
    if missing:
        raise SphereLabelError(f"SemanticKITTI frames missing: {', '.join(missing)}")
    grid = GridParams.model_validate(
        {"step_v_deg": 0.4, "step_h_deg": 0.2, "zenith_min_deg": 85.0, "zenith_max_deg": 120.0}
    )
    t0 = time.perf_counter()
    # a rotating LiDAR is sparse at range: allow wider neighbourhoods than a TLS needs
    fparams = FeatureParams.model_validate({"adaptive": True, "r_max": 1.0})
    train, test = (project_scan(read_scan(f), grid, args.stack, fparams) for f in files)
    prep = time.perf_counter() - t0
    res = _experiment(
        "SemanticKITTI 00 (frame 0 -> frame 1)",
        [train],
        [],
        [test],
        schema=load_schema("semantickitti_small"),
        args=args,
        epochs=args.kitti_epochs,
        tiles=TileParams(n_tiles=5, buffer=32),
        budget_s=args.kitti_budget_s,
    )
    res["prepare_s"] = prep
    return res


def _rows(res: dict[str, Any], previous: dict[str, Any] | None) -> list[list[Any]]:
    before = (previous or {}).get(res["key"], {})
    rows = []
    for key, sc in res["scores"].items():
        member = res["members"].get(key, {})
        old_train = before.get("members", {}).get(key, {}).get("train_s", "–")
        rows.append(
            [
                res["dataset"],
                key,
                sc["miou_no_void"],
                before.get("scores", {}).get(key, {}).get("miou_no_void", "–"),
                sc["oacc"],
                sc.get("auprc_mi", "–"),
                sc.get("auprc_entropy", "–"),
                f"{member['best_epoch']}/{member['epochs']}" if member else "–",
                member.get("train_s", "–"),
                old_train,
            ]
        )
    wall = before.get("train_wall_s") or sum(
        m.get("train_s", 0.0) for m in before.get("members", {}).values()
    )
    rows.append(
        [res["dataset"], "training phase (wall)", "", "", "", "", "", "", res["train_wall_s"]]
        + [wall or "–"]
    )
    return rows


def _before(previous: dict[str, Any] | None) -> str:
    if previous is None:
        return "no earlier run given (--previous)"
    return (
        f"the run of {previous.get('date', '?')} ({previous.get('jobs', 1)} training process(es) "
        f"of {previous.get('threads', '?')} thread(s))"
    )


def run(args: argparse.Namespace) -> int:
    import torch

    from spherelabel.errors import ConfigError

    from .report import markdown_table, write_results

    torch.set_num_threads(args.threads)
    wanted = {d.strip() for d in args.dataset.split(",") if d.strip()}
    if not wanted or wanted - {"synthetic", "kitti"}:
        raise ConfigError(f"--dataset {args.dataset!r}", hint="synthetic, kitti or both")
    previous = None
    if args.previous is not None:
        previous = json.loads(args.previous.read_text())
        previous = previous.get("results", previous)
    results: dict[str, Any] = {
        "threads": args.threads,
        "jobs": args.jobs,
        "stack": args.stack,
        "lr": args.lr,
        "budget_s": args.budget_s,
        "kitti_budget_s": args.kitti_budget_s,
    }
    if "kitti" in wanted:
        results["kitti"] = {"key": "kitti", **_kitti(args)}
    if "synthetic" in wanted:
        results["synthetic"] = {"key": "synthetic", **_synthetic(args)}
    if previous is not None:
        results["previous"] = {
            key: {
                "date": previous.get("date"),
                "scores": {k: v["miou_no_void"] for k, v in previous[key]["scores"].items()},
                "members": previous[key]["members"],
            }
            for key in ("synthetic", "kitti")
            if key in previous
        }
    rows: list[list[Any]] = []
    classes: list[str] = []
    for key in ("synthetic", "kitti"):
        if key in results:
            rows += _rows(results[key], previous)
            iou = results[key]["scores"]["ensemble"]["iou"]
            classes.append(
                f"{results[key]['dataset']}: "
                + ", ".join(f"{n} {v:.3f}" for n, v in iou.items() if v is not None)
            )
    table = markdown_table(
        [
            "data",
            "predictor",
            "test mIoU (no Void)",
            "before",
            "oAcc",
            "AUPRC MI",
            "AUPRC entropy",
            "best/run epochs",
            "train (s)",
            "before (s)",
        ],
        rows,
    )
    table += "\n\nEnsemble per-class IoU (test):\n\n" + "\n".join(f"- {c}" for c in classes)
    notes = (
        f"Demo-size members ({args.members}), stack {args.stack}, random init, CPU, members "
        f"trained {args.jobs or 'all'} at a time in separate processes of {args.threads} torch "
        "thread(s), "
        f"Adam lr {args.lr}, at most {args.epochs} epochs ({args.kitti_epochs} for KITTI), early "
        f"stopping patience {args.patience} on validation mIoU (on training loss for KITTI: one "
        f"training frame), no epoch started after {args.budget_s:g} s of the synthetic training "
        f"phase ({args.kitti_budget_s:g} s for KITTI). 'before' = {_before(previous)}. Goal: the "
        "synthetic training phase <= 20 min on 2 cores. Load average (1 min) at the end: "
        f"{os.getloadavg()[0]:.2f}. Synthetic: "
        f"{args.scans} train/val/test mangrove scans at {args.step}°. KITTI frames 0 and 1 are "
        "0.1 s apart (nearly the same scene), so its test score is optimistic. 'constant' = the "
        "most frequent training class everywhere (the anchor)."
    )
    doc = {} if args.doc is None else {"doc": args.doc}
    write_results("ensemble-quality", results, table, json_path=args.json, notes=notes, **doc)
    print(table)
    return 0
