"""``spherelabel simulate`` (simulated-annotator benchmark) and ``spherelabel ablate`` (features).

torch is imported inside the handlers, so ``spherelabel --help`` stays fast.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from spherelabel.errors import ConfigError

CPU_MEMBERS = "unet_tiny,segformer_mitb0,deeplabv3p_mnv2"

SIMULATE_EPILOG = """\
CPU defaults (6.5 min measured on 2 cores, docs/benchmarks.md): 4 pool + 2 test synthetic mangrove
scans on a 1° grid (135 x 360), members unet_tiny, segformer_mitb0, deeplabv3p_mnv2 on
IRZ_N3_CAP, 400 seed pixels per scan, 3 rounds of 4000 pixels, 8 epochs from scratch then 2 per
fine-tune (reference 14 epochs); the strategies and data-efficiency sizes run in 2 processes of
1 thread each (--workers 2: much faster than one process of 2 threads on a small CPU).
Quick check: --step 2 --pool 2 --test 1 --rounds 1 --budget 500 --members unet_tiny,unet_tiny
--epochs 2 --finetune-epochs 1.
GPU (the paper's setting): --step 0.25 --pool 12 --test 4 --rounds 5 --budget 100000
--seed-pixels 5000 --members unetpp_r34,deeplabv3p_effb3,segformer_mitb1 --epochs 40
--finetune-epochs 10 --tiles 5 --buffer 32 --batch-size 5 --efficiency-sizes 2,4,8
--min-area 50 --device cuda --workers 1 (several GPUs: one run per GPU, --device cuda:N).
"""

ABLATE_EPILOG = """\
CPU defaults: --synthetic 6 scans on a 1° grid, members unet_tiny, segformer_mitb0,
deeplabv3p_mnv2, 10 epochs, stacks IRZ,CAP,N3,PCA,IRZ_N3,IRZ_N3_CAP (a few minutes per stack on
2 cores). GPU (the paper's tables): --data DIR of 0.25° projected scans --stacks
IRZ_raw,IRZ,CAP,N3,PCA,MNF,ICA,IRZ_CAP,IRZ_N3,N3_CAP,IRZ_N3_CAP,IRZ_N3_CAP_PCA --members
unetpp_r34,deeplabv3p_effb3,segformer_mitb1 --epochs 50 --patience 5 --val-fraction 0.25
--tiles 5 --buffer 32 --batch-size 5 --device cuda.
"""


def _ints(text: str) -> list[int]:
    try:
        return [int(t) for t in text.split(",") if t.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a comma-separated list of integers"
        ) from None


def _names(text: str) -> list[str]:
    return [t.strip() for t in text.split(",") if t.strip()]


def _training_options(p: argparse.ArgumentParser, *, epochs: int) -> None:
    p.add_argument(
        "--members",
        type=_names,
        default=_names(CPU_MEMBERS),
        metavar="A,B,C",
        help=f"ensemble members; a name may repeat (seed ensemble); default {CPU_MEMBERS}",
    )
    p.add_argument("--epochs", type=int, default=epochs, help="epochs from scratch")
    p.add_argument("--lr", type=float, default=3e-3, help="Adam learning rate")
    p.add_argument("--batch-size", type=int, default=4, help="tiles per step")
    p.add_argument("--tiles", type=int, default=4, help="vertical tiles per scan")
    p.add_argument("--buffer", type=int, default=16, help="buffer columns per tile side")
    p.add_argument("--step", type=float, default=1.0, metavar="DEG", help="synthetic grid step")
    p.add_argument("--preset", default="mangrove", choices=["mangrove", "forest", "urban"])
    p.add_argument("--schema", metavar="S", help="class schema of --data (default: the scans')")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="auto", help="auto, cpu, cuda or cuda:N")
    p.add_argument("--threads", type=int, default=2, help="torch CPU threads (default 2)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    p.add_argument(
        "--bench-doc",
        action="store_true",
        help="also append the tables to docs/benchmarks.md (figures copied to docs/img)",
    )
    p.add_argument("--json", type=Path, metavar="FILE", help="with --bench-doc: results JSON")


def register(subparsers: Any) -> None:
    s = subparsers.add_parser(
        "simulate",
        help="simulated-annotator benchmark: correction strategies against pixels annotated",
        description=(
            "Seed a pool of scans with ground truth, then each round let an oracle annotator "
            "label the pixels a strategy picks (queue: the review queue's superpixel ranking; "
            "uncertainty: mutual-information regions; entropy: predictive-entropy regions; "
            "random: random blocks of the same sizes), up "
            "to --budget pixels, fine-tune the ensemble and score it on held-out scans. Writes "
            "simulate.json/.md/.png and data_efficiency.png/.md (mIoU against fully labelled "
            "scans) into --out."
        ),
        epilog=SIMULATE_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    s.add_argument(
        "--strategy",
        action="append",
        type=_names,
        metavar="S[,S]",
        help="strategies to compare, comma-separated or repeated: queue (the review queue's "
        "default ranking), uncertainty, entropy, random (default all four)",
    )
    s.add_argument(
        "--seeds",
        type=_ints,
        metavar="N,N",
        help="run once per seed and report mean ± sd and a noise-aware verdict (overrides --seed)",
    )
    s.add_argument("--rounds", type=int, default=3)
    s.add_argument(
        "--budget",
        type=int,
        default=4000,
        metavar="PIXELS",
        help="pixels annotated per round over the whole pool",
    )
    s.add_argument("--seed-pixels", type=int, default=400, metavar="N", help="per pool scan")
    s.add_argument("--pool", type=int, default=4, metavar="N", help="scans being annotated")
    s.add_argument("--test", type=int, default=2, metavar="N", help="held-out scans")
    s.add_argument(
        "--data",
        type=Path,
        metavar="DIR",
        help="labelled projected scans instead of synthetic ones (first --pool scans "
        "are the pool, the next --test the test set)",
    )
    s.add_argument("--stack", default="IRZ_N3_CAP")
    s.add_argument("--finetune-epochs", type=int, default=2)
    s.add_argument("--finetune-lr", type=float, help="default: --lr")
    s.add_argument(
        "--full-epochs",
        type=int,
        help="reference training epochs (default epochs + rounds x finetune-epochs)",
    )
    s.add_argument(
        "--efficiency-sizes",
        type=_ints,
        default=[1, 2],
        metavar="N,N",
        help="training-set sizes of the data-efficiency curve (plus the whole pool)",
    )
    s.add_argument("--target", type=float, default=0.95, help="share of the full mIoU to reach")
    s.add_argument("--min-area", type=int, default=8, help="smallest review region (pixels)")
    s.add_argument(
        "--queue-map",
        default="mutual_info",
        choices=["mutual_info", "entropy"],
        help="uncertainty map the queue strategy scores regions by (a project's review map)",
    )
    s.add_argument(
        "--top-fraction",
        type=float,
        default=0.05,
        help="share of pixels that are region candidates",
    )
    s.add_argument(
        "--self-train",
        action="store_true",
        help="also learn from confident pseudo-labels between corrections",
    )
    s.add_argument(
        "--tta-views",
        type=int,
        default=1,
        metavar="N",
        help="test-time views per member: the scan, its mirror, then both rolled in azimuth",
    )
    s.add_argument(
        "--mc-samples",
        type=int,
        default=1,
        metavar="N",
        help="MC-dropout passes per view (dropout before the head kept on at inference)",
    )
    s.add_argument(
        "--head-dropout",
        type=float,
        default=0.0,
        metavar="P",
        help="train with channel dropout of rate P before the head (MC-dropout's own rate)",
    )
    s.add_argument(
        "--loss",
        default="dice_ce",
        choices=["dice_ce", "lovasz_ce"],
        help="training loss: the paper's Dice + CE, or Lovász-softmax + CE",
    )
    s.add_argument(
        "--class-weighting",
        default="median_frequency",
        choices=["none", "median_frequency", "effective_number"],
        help="loss weight per class from the training labels",
    )
    s.add_argument(
        "--rare-repeat",
        type=int,
        default=2,
        metavar="N",
        help="times per epoch a tile holding a rare class is seen (1: off)",
    )
    s.add_argument(
        "--workers",
        type=int,
        metavar="N",
        help="processes for the independent jobs (default 2 on a CPU, 1 on a GPU); "
        "--threads is split between them",
    )
    s.add_argument(
        "--keep-checkpoints",
        action="store_true",
        help="keep member checkpoints under OUT/checkpoints",
    )
    _training_options(s, epochs=8)
    s.set_defaults(func=run_simulate)

    a = subparsers.add_parser(
        "ablate",
        help="feature-ablation: train the ensemble per feature stack, compare accuracy and cost",
        description=(
            "Train the same ensemble on the same split for each --stacks entry and tabulate "
            "oAcc, mAcc, mIoU with and without Void, per-class IoU, AUPRC, train and inference "
            "time: ablation.json/.md/.html (top three shaded)/.png in --out. Input: labelled "
            "projected scans (--data) holding every stack's channels, or --synthetic N."
        ),
        epilog=ABLATE_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    a.add_argument(
        "--stacks",
        type=_names,
        default=_names("IRZ,CAP,N3,PCA,IRZ_N3,IRZ_N3_CAP"),
        metavar="S,S",
        help="comma-separated stacks",
    )
    src = a.add_mutually_exclusive_group(required=True)
    src.add_argument("--data", type=Path, metavar="DIR", help="labelled projected scans")
    src.add_argument("--synthetic", type=int, metavar="N", help="generate N synthetic scans")
    a.add_argument("--patience", type=int, default=5)
    a.add_argument("--test-fraction", type=float, default=0.3)
    a.add_argument("--val-fraction", type=float, default=0.0)
    _training_options(a, epochs=10)
    a.set_defaults(func=run_ablate)


def _setup(args: argparse.Namespace) -> None:
    import torch

    if args.threads < 1:
        raise ConfigError(f"--threads must be >= 1, got {args.threads}")
    torch.set_num_threads(args.threads)


def _log(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def _validated(model: Any, **values: Any) -> Any:
    from pydantic import ValidationError

    try:
        return model(**values)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"]) or "options"
        raise ConfigError(f"--{where.replace('_', '-')}: {first['msg']}") from None


def _labelled(args: argparse.Namespace) -> tuple[list[Any], Any]:
    from models.dataset import load_samples
    from spherelabel.schemas import scans_schema

    samples = load_samples(args.data, require_labels=True)
    return samples, scans_schema([s.manifest for s in samples], args.schema)


def run_simulate(args: argparse.Namespace) -> int:
    from models.tiling import TileParams
    from spherelabel.oracle import OracleParams
    from spherelabel.review import ReviewParams
    from spherelabel.selection import SelectionParams

    from ..simulate import SimulateParams, run_simulation
    from ..simulation_report import (
        curve_table,
        efficiency_table,
        summary_table,
        verdict,
        write_outputs,
    )

    _setup(args)
    review = _validated(ReviewParams, min_area=args.min_area, top_fraction=args.top_fraction)
    params = _validated(
        SimulateParams,
        strategies=_strategies(args.strategy),
        rounds=args.rounds,
        budget=args.budget,
        seed_pixels=args.seed_pixels,
        pool_scans=args.pool,
        test_scans=args.test,
        preset=args.preset,
        step_deg=args.step,
        stack=args.stack,
        members=args.members,
        epochs=args.epochs,
        finetune_epochs=args.finetune_epochs,
        full_epochs=args.full_epochs,
        lr=args.lr,
        finetune_lr=args.finetune_lr,
        batch_size=args.batch_size,
        tiles=_validated(TileParams, n_tiles=args.tiles, buffer=args.buffer),
        self_train=args.self_train,
        tta_views=args.tta_views,
        mc_samples=args.mc_samples,
        head_dropout=args.head_dropout,
        loss=args.loss,
        class_weighting=args.class_weighting,
        rare_repeat=args.rare_repeat,
        efficiency_sizes=args.efficiency_sizes,
        target=args.target,
        oracle=OracleParams(review=review, selection=SelectionParams(map=args.queue_map)),
        seed=args.seed,
        device=args.device,
        workers=args.workers,
    )
    pool = test = schema = None
    if args.data is not None:
        samples, schema = _labelled(args)
        if len(samples) < args.pool + args.test:
            raise ConfigError(
                f"--data has {len(samples)} labelled scans, --pool + --test is "
                f"{args.pool + args.test}",
                path=args.data,
            )
        pool, test = samples[: args.pool], samples[args.pool : args.pool + args.test]
    work = args.out / "checkpoints" if args.keep_checkpoints else None
    if args.seeds:
        return _simulate_seeds(args, params, pool, test, schema)
    results = run_simulation(
        params, pool_samples=pool, test_samples=test, schema=schema, work_dir=work, log=_log
    )
    paths = write_outputs(results, args.out)
    table = summary_table(results)
    print(verdict(results) + "\n\n" + table)
    if args.bench_doc:
        text = (
            f"{verdict(results)}\n\n{table}\n\nPer round:\n\n{curve_table(results)}\n\n"
            f"Data efficiency (fully labelled pool scans):\n\n{efficiency_table(results)}"
        )
        _bench_doc(args, results, paths, text, ["png", "efficiency_png"])
    return 0


def _strategies(given: list[list[str]] | None) -> list[str]:
    from spherelabel.oracle import STRATEGIES

    if not given:
        return list(STRATEGIES)
    return [name for group in given for name in group]


def _simulate_seeds(
    args: argparse.Namespace, params: Any, pool: Any, test: Any, schema: Any
) -> int:
    from ..simulate_seeds import round_table, run_seeds, summary_table, write_seeds

    agg = run_seeds(
        params,
        args.seeds,
        out=args.out,
        log=_log,
        pool_samples=pool,
        test_samples=test,
        schema=schema,
    )
    paths = write_seeds(agg, args.out)
    table = summary_table(agg)
    print(table)
    if args.bench_doc:
        text = f"{table}\n\nPer round (mean ± sd over seeds):\n\n{round_table(agg)}"
        _bench_doc(args, agg, paths, text, ["png"])
    return 0


def run_ablate(args: argparse.Namespace) -> int:
    from models.tiling import TileParams
    from spherelabel.schemas import load_schema

    from ..ablate import AblateParams, run_ablation, write_outputs
    from ..experiment import synthetic_samples

    _setup(args)
    params = _validated(
        AblateParams,
        stacks=args.stacks,
        members=args.members,
        epochs=args.epochs,
        patience=args.patience,
        lr=args.lr,
        batch_size=args.batch_size,
        tiles=_validated(TileParams, n_tiles=args.tiles, buffer=args.buffer),
        test_fraction=args.test_fraction,
        val_fraction=args.val_fraction,
        seed=args.seed,
        device=args.device,
    )
    stacks = params.canonical_stacks()
    if args.data is not None:
        samples, schema = _labelled(args)
    else:
        if args.synthetic < 2:
            raise ConfigError(f"--synthetic needs at least 2 scans, got {args.synthetic}")
        _log(f"generating {args.synthetic} synthetic {args.preset} scans at {args.step}°")
        samples = synthetic_samples(
            args.preset,
            range(args.seed, args.seed + args.synthetic),
            step_deg=args.step,
            stacks=stacks,
        )
        schema = load_schema(args.schema or str(samples[0].manifest["source"]["schema"]))
    results = run_ablation(samples, schema=schema, params=params, log=_log)
    paths = write_outputs(results, args.out)
    table = paths["md"].read_text()
    print(table)
    print(paths["html"])
    if args.bench_doc:
        _bench_doc(args, results, paths, table, ["png", "global_png"])
    return 0


def _bench_doc(
    args: argparse.Namespace,
    results: dict[str, Any],
    paths: dict[str, Path],
    table: str,
    images: list[str],
) -> None:
    """Append ``table`` to docs/benchmarks.md with the figures copied into docs/img."""
    import shutil

    from ..bench.report import BENCH_DOC, write_results

    img_dir = BENCH_DOC.parent / "img"
    img_dir.mkdir(parents=True, exist_ok=True)
    figures = []
    for key in images:
        shutil.copyfile(paths[key], img_dir / paths[key].name)
        figures.append(f"![{paths[key].stem}](img/{paths[key].name})")
    p = results["params"]
    notes = (
        f"`spherelabel {args.command}`: members {', '.join(p['members'])}, grid "
        f"{results['grid'][0]} × {results['grid'][1]}, {p['epochs']} epochs, lr {p['lr']}, "
        f"device {p['device']}, {args.threads} thread(s); {results['seconds']:.0f} s wall. "
        f"Outputs in {args.out}."
    )
    write_results(
        args.command,
        results,
        table + "\n\n" + "\n".join(figures),
        json_path=args.json,
        notes=notes,
    )
