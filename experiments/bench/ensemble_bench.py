"""``spherelabel bench ensemble``: per-scan inference time of the ensemble, one training step per
member and peak memory, each against plain segmentation_models_pytorch in the same run.

Ours is the whole inference path (normalise, tile with wrapping buffers, channels-last forward,
stitch, softmax, ensemble statistics). The anchor is a plain loop that calls freshly built smp
models (the same architectures and encoders, NCHW) on the same tiles, all tiles in one batch. The
multi-encoder network on a 9-channel stack is compared with plain smp early fusion on 9 channels.
Weights are random (no download); timings do not depend on them.
"""

from __future__ import annotations

import argparse
import gc
import statistics
import sys
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

from models.registry import PAPER_ENSEMBLE, get_member_spec, parse_member_list


def register_bench(bench_subparsers: Any) -> None:
    p = bench_subparsers.add_parser(
        "ensemble",
        help="ensemble inference/training time and memory vs plain smp",
        description=__doc__.splitlines()[0] if __doc__ else None,
    )
    p.add_argument("--json", type=Path, metavar="FILE", help="write results as JSON")
    p.add_argument("--members", default=",".join(PAPER_ENSEMBLE), metavar="A,B,C")
    p.add_argument("--threads", type=int, default=2, help="torch CPU threads (default 2)")
    p.add_argument("--repeat", type=int, default=3, help="timed runs per measurement")
    p.add_argument("--height", type=int, default=540)
    p.add_argument("--width", type=int, default=1440)
    p.add_argument("--classes", type=int, default=6)
    p.add_argument("--no-multi", action="store_true", help="skip the 9-channel multi-encoder run")
    p.add_argument("--no-train", action="store_true", help="skip the training steps")
    p.add_argument("--device", default="cpu")
    p.set_defaults(func=run)


def _rss_kib(field: str) -> int | None:
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith(field):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


def _peak_reset() -> int | None:
    """Reset the peak resident memory (Linux VmHWM) to the current one; returns it (KiB)."""
    gc.collect()
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
    except OSError:
        return None
    return _rss_kib("VmRSS:")


def _timed(fn: Callable[[], object], repeat: int) -> tuple[float, list[float], float | None]:
    """Median time (after one warm-up run), all runs, and the peak memory the runs added above
    what the process held before them (MiB; None where Linux /proc is missing)."""
    fn()
    base = _peak_reset()
    runs = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        runs.append(time.perf_counter() - t0)
    peak = _rss_kib("VmHWM:")
    extra = None if base is None or peak is None else max(peak - base, 0) / 1024
    return statistics.median(runs), runs, extra


def _plain_smp(name: str, in_channels: int, classes: int) -> Any:
    import segmentation_models_pytorch as smp

    spec = get_member_spec(name)
    return smp.create_model(
        spec.arch,
        encoder_name=spec.encoder,
        encoder_weights=None,
        in_channels=in_channels,
        classes=classes,
        **spec.arch_kwargs,
    ).eval()


def _members(names: list[str], channels: list[str], classes: int, device: Any) -> list[Any]:
    import torch

    from models.checkpoint import CheckpointMeta, LoadedMember
    from models.infer import prepare_model
    from models.inputs import InputSpec
    from models.members import MemberConfig, build_member
    from spherelabel.schemas import ClassDef, ClassSchema

    schema = ClassSchema(
        name="bench",
        classes=[ClassDef(id=i, name=f"c{i}", color="#808080") for i in range(classes)],
    )
    c = len(channels)
    inputs = InputSpec(stack="bench", channels=channels, groups=[], mean=[0.5] * c, std=[0.25] * c)
    out = []
    for name in names:
        torch.manual_seed(0)
        config = MemberConfig(name=name, in_channels=c, num_classes=classes)
        meta = CheckpointMeta(member=config, inputs=inputs, class_schema=schema)
        out.append(LoadedMember(prepare_model(build_member(config), device), meta))
    return out


def _inference(names: list[str], c: int, args: argparse.Namespace, device: Any) -> dict[str, Any]:
    """Ours (full path) vs the plain smp loop on the same tiles, per member and for the ensemble."""
    import numpy as np
    import torch

    from models.dataset import ScanSample
    from models.infer import member_logits, predict_sample
    from models.tiling import TileParams, cut_tiles, plan_tiles

    rng = np.random.default_rng(0)
    h, w = args.height, args.width
    channels = [f"ch{i}" for i in range(c)]
    void = np.zeros((h, w), dtype=bool)
    void[: h // 10] = True  # a sky cap without returns, as in a real scan
    cube = rng.random((c, h, w), dtype=np.float32)
    sample = ScanSample(name="bench", cube=cube, channels=channels, void=void)
    members = _members(names, channels, args.classes, device)
    layout = plan_tiles(h, w, TileParams())
    tiles = cut_tiles(torch.from_numpy(cube), layout).to(device)
    plain = [_plain_smp(n, c, args.classes).to(device) for n in names]
    result: dict[str, Any] = {
        "channels": c,
        "fusion": "multi" if c > 3 else "early",
        "tiles": [layout.n_tiles, layout.tile_h, layout.tile_w],
        "members": {},
    }

    def run_plain(models: list[Any]) -> None:
        with torch.inference_mode():
            for model in models:
                model(tiles)

    def run_ours(member: Any, image: np.ndarray) -> None:
        member_logits(member.model, image, member.meta.tiles, device=device)

    for m, p in zip(members, plain, strict=True):
        _say(f"inference, {c} channels: {m.name}")
        image = m.meta.inputs.normalise(cube, void)
        ours, ours_runs, _ = _timed(partial(run_ours, m, image), args.repeat)
        base, base_runs, _ = _timed(partial(run_plain, [p]), args.repeat)
        params = sum(q.numel() for q in m.model.parameters()) / 1e6
        result["members"][m.name] = {
            "ours_s": ours,
            "ours_runs": ours_runs,
            "plain_smp_s": base,
            "plain_runs": base_runs,
            "ratio": ours / base,
            "params_m": params,
            "plain_params_m": sum(q.numel() for q in p.parameters()) / 1e6,
        }
    _say(f"inference, {c} channels: ensemble")
    ens, ens_runs, ens_mem = _timed(
        partial(predict_sample, members, sample, device=device), args.repeat
    )
    loop, loop_runs, loop_mem = _timed(partial(run_plain, plain), args.repeat)
    result.update(
        ensemble_s=ens,
        ensemble_runs=ens_runs,
        ensemble_peak_rss_mib=ens_mem,
        plain_loop_s=loop,
        plain_loop_runs=loop_runs,
        plain_loop_peak_rss_mib=loop_mem,
        ratio=ens / loop,
    )
    return result


def _train_steps(names: list[str], args: argparse.Namespace, device: Any) -> dict[str, Any]:
    """One Adam step on one scan's tiles (5 × 544 × 352), ours (Dice + CE, weights) vs plain CE."""
    import torch

    from models.infer import autocast
    from models.losses import dice_ce_loss
    from models.members import MemberConfig, build_member
    from models.tiling import TileParams, plan_tiles

    layout = plan_tiles(args.height, args.width, TileParams())
    n, th, tw = layout.n_tiles, layout.tile_h, layout.tile_w
    gen = torch.Generator().manual_seed(0)
    x = torch.rand(n, 3, th, tw, generator=gen).to(device)
    y = torch.randint(1, args.classes, (n, th, tw), generator=gen).to(device)
    wgt = torch.ones(n, th, tw, device=device)
    out: dict[str, Any] = {}
    for name in names:
        _say(f"training step: {name}")
        ours = build_member(MemberConfig(name=name, in_channels=3, num_classes=args.classes))
        plain = _plain_smp(name, 3, args.classes)
        res: dict[str, Any] = {}
        for label, model, loss_fn in (
            ("ours", ours, lambda z: dice_ce_loss(z, y, wgt, void_id=0)),
            ("plain_smp", plain, lambda z: torch.nn.functional.cross_entropy(z, y)),
        ):
            model.to(device).train()
            opt = torch.optim.Adam(model.parameters(), lr=1e-3)

            def step(model: Any = model, opt: Any = opt, loss_fn: Any = loss_fn) -> None:
                opt.zero_grad(set_to_none=True)
                with autocast(device):
                    z = model(x)
                loss_fn(z).backward()
                opt.step()

            t, runs, mem = _timed(step, 1)
            res[f"{label}_s"], res[f"{label}_peak_rss_mib"] = t, mem
            model.cpu()
        res["ratio"] = res["ours_s"] / res["plain_smp_s"]
        out[name] = res
        del ours, plain
        gc.collect()
    return out


def _say(message: str) -> None:
    print(f"bench ensemble: {message}", file=sys.stderr, flush=True)


def _mib(value: float | None) -> str:
    return "–" if value is None else f"{value:.0f}"


def run(args: argparse.Namespace) -> int:
    import torch

    from models.infer import resolve_device

    from .report import markdown_table, write_results

    names = parse_member_list(args.members)
    torch.set_num_threads(args.threads)
    device = resolve_device(args.device)
    results: dict[str, Any] = {
        "grid": [args.height, args.width],
        "threads": args.threads,
        "device": str(device),
        "torch": torch.__version__,
        "inference": {"irz_3ch": _inference(names, 3, args, device)},
    }
    if not args.no_multi:
        results["inference"]["multi_9ch"] = _inference(names, 9, args, device)
    if not args.no_train:
        results["train_step"] = _train_steps(names, args, device)

    rows = []
    for key, inf in results["inference"].items():
        for name, r in inf["members"].items():
            rows.append([key, name, r["params_m"], r["ours_s"], r["plain_smp_s"], r["ratio"], "–"])
        mem = f"{_mib(inf['ensemble_peak_rss_mib'])} / {_mib(inf['plain_loop_peak_rss_mib'])}"
        rows.append(
            [
                key,
                "ensemble (per scan)",
                "–",
                inf["ensemble_s"],
                inf["plain_loop_s"],
                inf["ratio"],
                mem,
            ]
        )
    for name, r in results.get("train_step", {}).items():
        mem = f"{_mib(r['ours_peak_rss_mib'])} / {_mib(r['plain_smp_peak_rss_mib'])}"
        rows.append(["train step", name, "–", r["ours_s"], r["plain_smp_s"], r["ratio"], mem])
    table = markdown_table(
        [
            "input",
            "member",
            "params (M)",
            "ours (s)",
            "plain smp (s)",
            "ratio",
            "peak extra RSS MiB ours / plain",
        ],
        rows,
    )
    notes = (
        f"Ensemble {', '.join(names)} on a {args.height} × {args.width} scan, {args.threads} torch "
        f"thread(s), {device}, random weights; tiles "
        f"{results['inference']['irz_3ch']['tiles']} in one batch. Ours = normalise + tiles with "
        "wrapping buffers + channels-last forward + stitch + softmax + ensemble statistics; plain "
        "smp = the same architectures called on the same tiles (NCHW). The 9-channel row compares "
        "our multi-encoder network (one encoder per group) with plain smp early fusion. Median of "
        f"{args.repeat} runs after a warm-up; train step: one Adam step on one scan's tiles, after "
        "a warm-up step (ours: Dice + CE with pixel weights; plain: CE). Peak extra RSS = the "
        "process's peak resident memory during the timed runs minus what it held before."
    )
    write_results("ensemble", results, table, json_path=args.json, notes=notes)
    print(table)
    return 0
