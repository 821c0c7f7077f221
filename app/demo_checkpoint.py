"""``spherelabel demo-checkpoint``: the demo's starting ensemble, trained by the project's own code.

``spherelabel demo`` imports this ensemble as its first model version instead of training one
(``models/pretrained/demo``, committed), so its first run is ready in minutes on two CPU cores;
the first retrain after corrections fine-tunes it. What this command does, each step printing
progress lines:

1. synthesises mangrove scans with seeds that are not the demo's own (``--seed`` 100 on; the
   demo's scans are seeds 0–11, so its predictions are on unseen scans) and projects, featurises
   and maps each exactly as the demo project's ingest does (``DemoSettings``' grid and stacks,
   default feature and map parameters); the full ground truth is the labels;
2. trains each member with a train job's parameters (``workers.training.member_params`` of the
   plan a train job with these options would write) on the training scans, one process per
   member with one torch thread each, the last ``--val-scans`` scans held out for validation;
3. scores the ensemble on the held-out scans (pooled mIoU without Void, AUPRC of mutual
   information) and writes each member as ``<i>_<member>.pt`` with float16 parameters, the score
   and the recipe in every member's metadata (``metrics["ensemble"]``), then scores the written
   files again: the number recorded is the one of the float16 weights the demo loads.
"""

from __future__ import annotations

import argparse
import shlex
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import TYPE_CHECKING, Any

from spherelabel.errors import ConfigError

from .demo import DEFAULT_SCANS, DEMO_CHECKPOINT, DemoSettings

if TYPE_CHECKING:
    from models.dataset import ScanSample

PRESET = "mangrove"
MEMBERS = "deeplabv3p_mnv2,segformer_mitb0"
"""Two of the demo-size members: U-Net / ResNet-18 would add 25 MB of float16 weights."""


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "demo-checkpoint",
        help="train the demo's starting ensemble on synthetic scans (models/pretrained/demo)",
        description=(
            "Train the ensemble `spherelabel demo` starts from: synthetic mangrove scans (seeds "
            "apart from the demo's), projected as the demo project does, full ground truth, "
            "a train job's parameters; float16 member checkpoints with their recipe and "
            "validation score in the metadata."
        ),
    )
    p.add_argument(
        "--out", type=Path, default=DEMO_CHECKPOINT, help="folder (models/pretrained/demo)"
    )
    p.add_argument("--members", default=MEMBERS, help=f"ensemble members, in order ({MEMBERS})")
    p.add_argument("--scans", type=int, default=16, help="training scans (16)")
    p.add_argument("--val-scans", type=int, default=4, help="validation scans (4)")
    p.add_argument("--seed", type=int, default=100, help="first synthetic seed (100)")
    p.add_argument("--epochs", type=int, default=12, help="epochs (12)")
    p.add_argument("--patience", type=int, default=4, help="early-stopping patience (4)")
    p.add_argument("--processes", type=int, default=2, help="parallel processes (2)")
    p.set_defaults(func=run)


def _say(text: str) -> None:
    print(f"demo-checkpoint: {text}", flush=True)


def _sample(seed: int, settings: DemoSettings) -> ScanSample:
    """One synthetic scan as the demo project's ingest would store it, labelled with its full
    ground truth, holding only the channels of the training stack."""
    from models.dataset import sample_from_cube
    from models.inputs import stack_channels
    from spherelabel.features import FeatureParams, compute_features
    from spherelabel.maps import MapParams, build_cube, label_mask
    from spherelabel.projection import GridParams, project
    from spherelabel.scanner_pose import resolve_scanner_pose
    from spherelabel.synthetic import generate_scan

    scan = resolve_scanner_pose(generate_scan(PRESET, seed=seed))
    scan.name = f"{PRESET}_{seed:03d}"
    xyz = scan.scanner_xyz()
    projection = project(
        xyz, GridParams(step_v_deg=settings.step_deg, step_h_deg=settings.step_deg)
    )
    fparams = FeatureParams()
    cube = build_cube(
        scan, projection, compute_features(xyz, fparams), stacks=list(settings.stacks),
        params=MapParams(), feature_params=fparams,
    )  # fmt: skip
    assert scan.labels is not None  # synthetic scans carry their ground truth
    sample = sample_from_cube(scan.name, cube, label_mask(projection, scan.labels))
    channels = stack_channels(settings.train_stack)[1]
    sample.cube, sample.channels = sample.select(channels), channels
    return sample


def _train(
    name: str, seed: int, train: list[ScanSample], val: list[ScanSample], epochs: int,
    patience: int, stack: str, out: Path,
) -> Path:  # fmt: skip
    """Train one member in this process (one torch thread) into ``out``; progress lines."""
    import torch

    from contracts.jobs import TrainOptions, TrainPayload
    from contracts.train import TrainParams
    from models.train import EpochReport, train_member
    from spherelabel.schemas import load_schema
    from workers.training import member_params

    torch.set_num_threads(1)
    opts = TrainOptions(member_names=[name], stack=stack, patience=patience)
    # the parameters a train job with these options plans (its payload's project is not read)
    plan = TrainParams.from_job(TrainPayload(project_id=1, epochs=epochs, options=opts), opts)

    def show(r: EpochReport) -> None:
        miou = "" if r.val is None else f", val mIoU {r.score:.4f}"
        _say(f"{name} epoch {r.epoch}/{epochs}: loss {r.train_loss:.4f}{miou} "
             f"({r.seconds:.0f} s){' *' if r.best else ''}")  # fmt: skip

    train_member(
        name, train, val, schema=load_schema("mangrove3d"), stack=stack,
        params=member_params(plan, seed=seed, device="cpu"), out=out, on_epoch=show,
    )  # fmt: skip
    return out


def _round_to_half(model: Any) -> None:
    """Round the parameters through float16 in place: the weights the written files will hold."""
    for param in model.parameters():
        param.data = param.data.half().float()


def run(args: argparse.Namespace) -> int:
    from models.checkpoint import load_checkpoint, save_checkpoint
    from models.registry import parse_member_list
    from workers.ensemble import score

    names = parse_member_list(args.members)
    for flag, value in (("--scans", args.scans), ("--val-scans", args.val_scans),
                        ("--epochs", args.epochs), ("--patience", args.patience),
                        ("--processes", args.processes)):  # fmt: skip
        if value < 1:
            raise ConfigError(f"{flag} must be at least 1, got {value}")
    if args.seed < DEFAULT_SCANS:
        raise ConfigError(
            f"--seed {args.seed} overlaps the demo's own scans (seeds 0–{DEFAULT_SCANS - 1})",
            hint="the demo predicts its own scans: train on others",
        )
    settings = DemoSettings()
    t0 = time.perf_counter()
    seeds = list(range(args.seed, args.seed + args.scans + args.val_scans))
    samples: list[ScanSample] = []
    with ProcessPoolExecutor(max_workers=args.processes) as pool:
        for k, sample in enumerate(pool.map(_sample, seeds, [settings] * len(seeds))):
            samples.append(sample)
            _say(f"scan {sample.name} projected ({k + 1}/{len(seeds)}, "
                 f"{time.perf_counter() - t0:.0f} s)")  # fmt: skip
    train, val = samples[: args.scans], samples[args.scans :]
    args.out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=args.out.parent) as tmp:
        outs = [Path(tmp) / f"{i}_{name}.pt" for i, name in enumerate(names)]
        _say(f"training {', '.join(names)} on {len(train)} scans, {len(val)} held out, "
             f"stack {settings.train_stack}, up to {args.epochs} epochs")  # fmt: skip
        with ProcessPoolExecutor(max_workers=min(args.processes, len(names))) as pool:
            futures = [
                pool.submit(_train, name, i, train, val, args.epochs, args.patience,
                            settings.train_stack, out)
                for i, (name, out) in enumerate(zip(names, outs, strict=True))
            ]  # fmt: skip
            members = [load_checkpoint(f.result()) for f in futures]
    full = score(members, val, "cpu")
    for m in members:
        _round_to_half(m.model)
    scores = score(members, val, "cpu")
    recipe = {
        "command": shlex.join(["spherelabel", *sys.argv[1:]]),
        "preset": PRESET,
        "labels": "full ground truth",
        "train_seeds": seeds[: args.scans],
        "val_seeds": seeds[args.scans :],
        "step_deg": settings.step_deg,
        "stack": settings.train_stack,
        "members": names,
        "epochs": args.epochs,
        "patience": args.patience,
    }
    for old in args.out.glob("*.pt"):
        old.unlink()
    size = 0
    for path, m in zip(outs, members, strict=True):
        m.meta.metrics["ensemble"] = {
            "val": scores,  # of the float16 weights, as the demo loads them
            "val_miou_float32": full["miou_no_void"],
            "recipe": recipe,
        }
        size += save_checkpoint(args.out / path.name, m.model, m.meta, half=True).stat().st_size
    _say(f"ensemble val mIoU (no Void) {scores['miou_no_void']:.4f} with float16 weights "
         f"({full['miou_no_void']:.4f} float32), AUPRC(MI) {scores.get('auprc_mi')}; "
         f"{len(members)} files, {size / 2**20:.1f} MiB in {args.out} "
         f"({time.perf_counter() - t0:.0f} s)")  # fmt: skip
    return 0
