"""``spherelabel simulate``: the benchmark loop, its outputs and the pixels-to-target rule."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from PIL import Image

from app.main import main
from experiments.simulate import SimulateParams, compare, pixels_to_reach

TINY = [
    "--step",
    "2",
    "--pool",
    "2",
    "--test",
    "1",
    "--rounds",
    "2",
    "--budget",
    "300",
    "--seed-pixels",
    "100",
    "--members",
    "unet_tiny,unet_tiny",
    "--epochs",
    "1",
    "--finetune-epochs",
    "1",
    "--full-epochs",
    "1",
    "--efficiency-sizes",
    "1",
    "--tiles",
    "2",
    "--threads",
    "1",
    "--device",
    "cpu",
]


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("simulate")
    assert main(["simulate", *TINY, "--out", str(out)]) == 0
    return out, json.loads((out / "simulate.json").read_text())


@pytest.mark.slow
def test_outputs_exist_and_are_plausible(run: tuple[Path, dict]) -> None:
    out, res = run
    for name in (
        "simulate.json",
        "simulate.md",
        "simulate.png",
        "data_efficiency.png",
        "data_efficiency.md",
    ):
        assert (out / name).is_file(), name
    for png in ("simulate.png", "data_efficiency.png"):
        with Image.open(out / png) as img:
            img.verify()
    assert set(res["strategies"]) == {"queue", "uncertainty", "random", "entropy"}
    table = (out / "simulate.md").read_text()
    assert "pixels to 95 % of full mIoU" in table and "full labels (reference)" in table
    assert "random correction at equal pixels" in table
    for result in res["strategies"].values():
        curve = result["curve"]
        assert [p["round"] for p in curve] == [0, 1, 2]
        assert curve[0]["pixels"] == 2 * 100  # the seed labels of the two pool scans
        for prev, point in zip(curve, curve[1:], strict=False):
            added = point["pixels"] - prev["pixels"]
            assert added == point["round_pixels"] and 0 < added <= 300
            assert 0 <= point["corrected"] <= added
        for p in curve:
            assert 0.0 <= p["miou_no_void"] <= 1.0 and 0.0 <= p["oacc"] <= 1.0
        need = result["pixels_to_target"]
        assert need is None or curve[0]["pixels"] <= need <= curve[-1]["pixels"]
    starts = {json.dumps(r["curve"][0], sort_keys=True) for r in res["strategies"].values()}
    assert len(starts) == 1  # round 0 is shared
    ref = res["reference"]
    assert ref["pixels"] == res["pool_pixels"] and 0 <= ref["miou_no_void"] <= 1
    assert res["target_miou"] == pytest.approx(0.95 * ref["miou_no_void"])
    assert [e["scans"] for e in res["efficiency"]] == [1, 2]
    assert res["efficiency"][-1]["miou_no_void"] == ref["miou_no_void"]
    assert "uncertainty_vs_random" in res["comparison"]


@pytest.mark.slow
def test_strategies_annotate_different_pixels(run: tuple[Path, dict]) -> None:
    _, res = run
    corrected = {n: r["curve"][1]["corrected"] for n, r in res["strategies"].items()}
    # the same budget, different pixels: at least two strategies corrected different counts
    assert len(set(corrected.values())) > 1, corrected


def test_pixels_to_reach_interpolates_the_first_crossing() -> None:
    curve = [
        {"pixels": 100, "miou_no_void": 0.4},
        {"pixels": 300, "miou_no_void": 0.6},
        {"pixels": 500, "miou_no_void": 0.8},
    ]
    assert pixels_to_reach(curve, 0.5) == pytest.approx(200)
    assert pixels_to_reach(curve, 0.3) == 100
    assert pixels_to_reach(curve, 0.9) is None


def test_compare_at_equal_pixels() -> None:
    def curve(ys: list[float]) -> dict:
        return {"curve": [{"pixels": 100 * i, "miou_no_void": y} for i, y in enumerate(ys)]}

    cmp = compare({"random": curve([0.3, 0.4, 0.5]), "uncertainty": curve([0.3, 0.5, 0.5])})
    got = cmp["uncertainty_vs_random"]
    assert got["mean_gain"] == pytest.approx(0.05) and got["rounds_better"] == 1
    assert compare({"uncertainty": curve([0.1])}) == {}


def test_bad_settings_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["simulate", "--rounds", "0", "--out", str(tmp_path)]) == 2
    assert main(["simulate", "--members", "nope", "--out", str(tmp_path)]) == 2
    assert main(["simulate", "--data", str(tmp_path / "none"), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and all(e.startswith("spherelabel simulate: error:") for e in err)
    with pytest.raises(ValueError, match="strategies"):
        SimulateParams(strategies=["uncertainty", "uncertainty"])


def test_verdict_is_a_tie_inside_the_spread() -> None:
    from experiments.simulate_seeds import verdict_word

    assert verdict_word(0.03, 0.04) == "tie"
    assert verdict_word(-0.03, 0.04) == "tie"
    assert verdict_word(0.05, 0.01) == "better"
    assert verdict_word(-0.05, 0.01) == "worse"
    assert verdict_word(0.05, None) == "one seed: no spread"


@pytest.mark.slow
def test_seeds_report_mean_spread_and_the_queue(tmp_path: Path) -> None:
    base = [a for a in TINY]
    base[base.index("--rounds") + 1] = "1"
    base[base.index("--efficiency-sizes") + 1] = ""
    args = ["simulate", *base, "--strategy", "queue,random", "--seeds", "0,1"]
    assert main([*args, "--out", str(tmp_path)]) == 0
    agg = json.loads((tmp_path / "simulate_mangrove_seeds.json").read_text())
    assert agg["seeds"] == [0, 1]
    for seed in (0, 1):
        assert (tmp_path / f"seed{seed}" / "simulate.json").is_file()
    queue = agg["strategies"]["queue"]
    assert queue["verdict"] in {"better", "worse", "tie"}
    assert queue["gain_vs_random"]["n"] == 2 and queue["gain_vs_random"]["std"] is not None
    last = queue["curve"][-1]
    assert last["miou_no_void"]["n"] == 2 and last["top20_classes"]["mean"] >= 1
    assert 0 < last["error_rate"]["mean"] < 1 and 0 <= last["oacc_no_void"]["mean"] <= 1
    table = (tmp_path / "simulate_mangrove_seeds.md").read_text()
    assert "mean ± sd" in table and "error rate (AUPRC by chance)" in table
    with Image.open(tmp_path / "simulate_mangrove_seeds.png") as img:
        img.verify()
