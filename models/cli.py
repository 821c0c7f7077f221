"""``spherelabel train``, ``predict``, ``evaluate`` and the ensemble benchmarks.

torch and segmentation_models_pytorch are imported inside the handlers, so ``spherelabel --help``
stays fast and the CLI parser builds without them.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from contracts.members import DEFAULT_MEMBERS
from spherelabel.errors import ConfigError

from .registry import member_names, parse_member_list


def register(subparsers: Any) -> None:
    _register_train(subparsers)
    _register_predict(subparsers)
    _register_evaluate(subparsers)


def _register_train(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "train",
        help="train ensemble members on projected scans",
        description=(
            "Train each member independently on the labelled projected scans in --data (folders "
            "written by `spherelabel project`) and write one self-describing checkpoint per "
            "member, <member>.pt, plus train_report.json into --out. Members: "
            + ", ".join(member_names())
        ),
    )
    p.add_argument("--data", type=Path, required=True, metavar="DIR", help="projected scans")
    p.add_argument(
        "--masks", type=Path, metavar="DIR", help="label masks <scan>.png (default: labels.png)"
    )
    p.add_argument(
        "--pseudo", type=Path, metavar="DIR", help="`spherelabel predict` output to self-train on"
    )
    p.add_argument(
        "--members",
        default=",".join(DEFAULT_MEMBERS),
        metavar="A,B,C",
        help=f"comma-separated members (default {','.join(DEFAULT_MEMBERS)})",
    )
    p.add_argument("--stack", required=True, metavar="NAME", help="feature stack, e.g. IRZ_N3_CAP")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="checkpoint folder")
    p.add_argument("--schema", metavar="S", help="class schema (default: the scans' own)")
    p.add_argument("--epochs", type=int, default=50)
    p.add_argument("--patience", type=int, default=5, help="early-stopping patience (epochs)")
    p.add_argument("--val-split", type=float, default=0.2, help="share of scans for validation")
    p.add_argument("--lr", type=float, default=1e-3, help="Adam learning rate")
    p.add_argument("--batch-size", type=int, default=5, help="tiles per step")
    p.add_argument("--tiles", type=int, default=5, help="vertical tiles per scan")
    p.add_argument("--buffer", type=int, default=32, help="buffer columns per tile side")
    p.add_argument("--fusion", choices=["multi", "early"], default="multi")
    p.add_argument("--channel-shuffle", action="store_true", help="shuffle channels in groups")
    p.add_argument("--pseudo-weight", type=float, default=0.3)
    p.add_argument("--pseudo-threshold", type=float, default=0.9)
    p.add_argument(
        "--encoder-weights",
        metavar="imagenet|DIR",
        help="ImageNet encoder weights: 'imagenet' (smp hub; downloads) or a folder of "
        "<encoder>.safetensors/.pth; default random initialisation",
    )
    p.add_argument(
        "--init-from", type=Path, metavar="DIR", help="warm start from <DIR>/<member>.pt"
    )
    p.add_argument("--device", default="auto", help="auto, cpu, cuda or cuda:N")
    p.add_argument("--threads", type=int, help="torch CPU threads")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=run_train)


def _register_predict(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "predict",
        help="pseudo-labels and uncertainty maps of the ensemble",
        description=(
            "Run every member checkpoint of --model on each projected scan of --data and write "
            "<out>/<scan>/pseudo_label.png, mi.npy, entropy.npy, expected_entropy.npy, "
            "confidence.npy, member_labels.npy and previews/*.png."
        ),
    )
    p.add_argument("--model", type=Path, required=True, metavar="DIR", help="checkpoint folder")
    p.add_argument("--data", type=Path, required=True, metavar="DIR", help="projected scans")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    p.add_argument(
        "--combine",
        choices=["mean_prob", "mean_logit"],
        default="mean_prob",
        help="ensemble distribution: mean of probabilities (default, MI >= 0) or of logits (paper)",
    )
    p.add_argument("--batch-size", type=int, help="tiles per forward pass (default: one scan)")
    p.add_argument("--device", default="auto")
    p.add_argument("--threads", type=int, help="torch CPU threads")
    p.add_argument("--no-previews", action="store_true")
    p.add_argument(
        "--tta-views",
        type=int,
        default=1,
        metavar="N",
        help="test-time views per member (the scan, its mirror, both rolled in azimuth)",
    )
    p.set_defaults(func=run_predict)


def _register_evaluate(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "evaluate",
        help="score predictions against ground-truth masks",
        description=(
            "oAcc, mAcc and mIoU with and without Void, per-class IoU, and AUPRC of the "
            "uncertainty maps against the error mask beside the error rate (the AUPRC of a "
            "chance detector), per scan and pooled over all scans."
        ),
    )
    p.add_argument("--pred", type=Path, required=True, metavar="DIR", help="`predict` output")
    p.add_argument(
        "--truth",
        type=Path,
        required=True,
        metavar="DIR",
        help="projected scans (their labels.png) or a folder of <scan>.png masks",
    )
    p.add_argument("--schema", metavar="S", help="class schema (default: the prediction's)")
    p.add_argument("--json", type=Path, metavar="FILE", help="also write the scores as JSON")
    p.set_defaults(func=run_evaluate)


def _threads(n: int | None) -> None:
    import torch

    if n is not None:
        if n < 1:
            raise ConfigError(f"--threads must be >= 1, got {n}")
        torch.set_num_threads(n)


def _schema(args: argparse.Namespace, samples: list[Any]) -> Any:
    from spherelabel.schemas import scans_schema

    return scans_schema([s.manifest for s in samples], args.schema)


def run_train(args: argparse.Namespace) -> int:
    from pydantic import ValidationError

    from .dataset import load_samples, split_samples
    from .members import weights_note
    from .tiling import TileParams
    from .train import EpochReport, TrainParams, train_member

    names = parse_member_list(args.members)
    _threads(args.threads)
    try:
        params = TrainParams(
            epochs=args.epochs,
            patience=args.patience,
            lr=args.lr,
            batch_size=args.batch_size,
            tiles=TileParams(n_tiles=args.tiles, buffer=args.buffer),
            fusion=args.fusion,
            seed=args.seed,
            device=args.device,
            channel_shuffle=args.channel_shuffle,
            pseudo_weight=args.pseudo_weight,
            pseudo_threshold=args.pseudo_threshold,
        )
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"])
        raise ConfigError(f"--{where.replace('_', '-')}: {first['msg']}") from None
    samples = load_samples(
        args.data, masks_dir=args.masks, pseudo_dir=args.pseudo, require_labels=True
    )
    schema = _schema(args, samples)
    train, val = split_samples(samples, args.val_split, seed=args.seed)
    print(
        f"train: {len(train)} scan(s), validation: {len(val)}, classes {schema.name}, "
        f"stack {args.stack}; {weights_note(args.encoder_weights)}",
        file=sys.stderr,
    )
    report: dict[str, Any] = {
        "members": {},
        "train": [s.name for s in train],
        "val": [s.name for s in val],
    }
    for name in names:

        def show(r: EpochReport, name: str = name) -> None:
            val_text = "" if r.val is None else f", val mIoU {r.score:.4f}"
            star = " *" if r.best else ""
            print(
                f"{name} epoch {r.epoch}: loss {r.train_loss:.4f}{val_text} "
                f"({r.seconds:.1f} s){star}",
                file=sys.stderr,
            )

        init = None if args.init_from is None else args.init_from / f"{name}.pt"
        result = train_member(
            name,
            train,
            val,
            schema=schema,
            stack=args.stack,
            params=params,
            encoder_weights=args.encoder_weights,
            init_from=init,
            out=args.out / f"{name}.pt",
            on_epoch=show,
        )
        val_scores = result.meta.metrics.get("val") or {}
        report["members"][name] = {
            "checkpoint": str(args.out / f"{name}.pt"),
            "best_epoch": result.best_epoch,
            "val_miou_no_void": val_scores.get("miou_no_void"),
            "history": result.meta.metrics.get("history"),
        }
        miou = val_scores.get("miou_no_void")
        print(
            f"{name}: best epoch {result.best_epoch}"
            + ("" if miou is None else f", val mIoU (no Void) {miou:.4f}")
            + f" -> {args.out / (name + '.pt')}"
        )
    (args.out / "train_report.json").write_text(json.dumps(report, indent=1))
    return 0


def run_predict(args: argparse.Namespace) -> int:
    from spherelabel.errors import SphereLabelError

    from .checkpoint import checkpoint_files, load_checkpoint
    from .dataset import load_sample, scan_folders
    from .infer import predict_sample, resolve_device
    from .predictions import save_prediction

    _threads(args.threads)
    device = resolve_device(args.device)
    members = [load_checkpoint(p, device=device) for p in checkpoint_files(args.model)]
    schema = members[0].meta.class_schema
    names = [m.name for m in members]
    for folder in scan_folders(args.data):
        sample = load_sample(folder)
        try:
            stats = predict_sample(
                members,
                sample,
                device=device,
                combine=args.combine,
                batch_size=args.batch_size,
                views=args.tta_views,
            )
        except SphereLabelError as exc:
            raise type(exc)(exc.problem, path=folder, hint=exc.hint) from exc
        out = save_prediction(
            args.out / sample.name,
            stats,
            schema=schema,
            members=names,
            scan=sample.name,
            previews=not args.no_previews,
        )
        valid = ~stats.void
        mi = float(stats.mutual_info[valid].mean()) if valid.any() else 0.0
        print(f"{out}: {', '.join(names)}; mean MI {mi:.4f} nats")
    return 0


def run_evaluate(args: argparse.Namespace) -> int:
    from spherelabel.schemas import load_schema

    from .predictions import evaluate_predictions, report_table

    schema = load_schema(args.schema) if args.schema else None
    report = evaluate_predictions(args.pred, args.truth, schema=schema)
    print(report_table(report))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=1))
    return 0
