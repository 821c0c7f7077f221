"""``spherelabel ablate``: one row per stack, the paper's table layout, top-3 shading, costs."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from PIL import Image

from app.main import main
from experiments.ablate import split_scans, table_rows, write_outputs
from spherelabel.errors import ConfigError
from tests.models.conftest import toy_scan


@pytest.mark.slow
def test_synthetic_ablation_has_a_row_per_stack(tmp_path: Path) -> None:
    out = tmp_path / "ablate"
    args = [
        "ablate",
        "--synthetic",
        "3",
        "--step",
        "2",
        "--stacks",
        "IRZ,N3,IRZ_N3",
        "--members",
        "unet_tiny,unet_tiny",
        "--epochs",
        "1",
        "--tiles",
        "2",
        "--threads",
        "1",
        "--device",
        "cpu",
        "--out",
        str(out),
    ]
    assert main(args) == 0
    res = json.loads((out / "ablation.json").read_text())
    assert [r["stack"] for r in res["rows"]] == ["IRZ", "N3", "IRZ_N3"]
    assert [r["channels"] for r in res["rows"]] == [3, 3, 6]
    assert len(res["split"]["test"]) == 1 and len(res["split"]["train"]) == 2
    for r in res["rows"]:
        assert 0 <= r["miou_no_void"] <= r["miou"] <= 1  # Void (trivially right) lifts mIoU
        assert 0 <= r["oacc"] <= 1 and len(r["iou"]) == len(res["classes"])
        assert r["train_s"] > 0 and r["infer_s_per_scan"] > 0 and r["parameters"] > 0
    page = (out / "ablation.html").read_text()
    assert page.count("<tr>") == 1 + 3  # header + one row per stack
    assert 'class="top1"' in page and 'class="top2"' in page and 'class="top3"' in page
    md = (out / "ablation.md").read_text().splitlines()
    assert len(md) == 2 + 3 and "mIoU (no Void)" in md[0]
    for png in ("ablation.png", "ablation_global.png"):
        with Image.open(out / png) as img:
            img.verify()


def _results(values: list[float]) -> dict:
    rows = [
        {
            "stack": f"S{i}",
            "channels": 3,
            "oacc": v,
            "macc": v,
            "miou": v,
            "miou_no_void": v,
            "auprc_mi": v,
            "iou": [1.0, v],
            "train_s": 10.0 * (i + 1),
            "train_s_per_epoch": 1.0,
            "infer_s_per_scan": 0.1,
            "parameters": 2_000_000,
        }
        for i, v in enumerate(values)
    ]
    return {
        "classes": ["Void", "Ground"],
        "rows": rows,
        "grid": [10, 20],
        "split": {"train": ["a"], "val": [], "test": ["b"]},
        "params": {"members": ["unet_tiny"]},
    }


def test_table_shades_the_top_three_of_each_metric(tmp_path: Path) -> None:
    res = _results([0.5, 0.9, 0.7, 0.8, 0.1])
    headers, rows, ranked = table_rows(res)
    assert headers[:5] == ["#ch", "stack", "oAcc", "mAcc", "mIoU"]
    assert "IoU Ground" in headers and "mIoU (no Void)" in headers and "train (s)" in headers
    assert headers.index("train (s)") not in ranked  # costs are reported, not ranked
    paths = write_outputs(res, tmp_path)
    page = paths["html"].read_text()
    miou_cells = [row.split("</td>")[4] for row in page.split("<tr>")[2:]]
    shades = [c.split('class="')[1][:4] if 'class="' in c else "" for c in miou_cells]
    assert shades == ["", "top1", "top3", "top2", ""]


def test_split_is_by_whole_scans() -> None:
    samples = [toy_scan(str(i), i, h=8, w=16) for i in range(5)]
    train, val, test = split_scans(samples, 0.4, 0.34, seed=0)
    assert (len(train), len(val), len(test)) == (2, 1, 2)
    names = [s.name for s in train + val + test]
    assert sorted(names) == [str(i) for i in range(5)]
    with pytest.raises(ConfigError):
        split_scans(samples[:1], 0.3, 0.0, seed=0)


def test_missing_channels_fail_before_training(tmp_path: Path) -> None:
    from experiments.ablate import AblateParams, run_ablation
    from spherelabel.schemas import load_schema

    samples = [toy_scan(str(i), i, h=8, w=16) for i in range(2)]  # IRZ, N3, CAP only
    params = AblateParams(stacks=["IRZ", "PCA"], members=["unet_tiny"], device="cpu")
    with pytest.raises(ConfigError, match="lacks channel"):
        run_ablation(samples, schema=load_schema("mangrove3d"), params=params)
