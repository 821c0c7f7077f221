"""`spherelabel train / predict / evaluate` end to end on projected synthetic scans."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from app.main import main
from spherelabel.render import read_png


def _project(out: Path, seed: int) -> Path:
    from spherelabel.features import FeatureParams, compute_features
    from spherelabel.maps import build_cube, label_mask
    from spherelabel.projected import save_projected
    from spherelabel.projection import GridParams, project
    from spherelabel.schemas import load_schema
    from spherelabel.synthetic import SynthParams, generate_scan

    scan = generate_scan(
        "mangrove", seed, SynthParams.model_validate({"step_v_deg": 1.5, "step_h_deg": 1.2})
    )
    grid = GridParams.model_validate({"step_v_deg": 1.5, "step_h_deg": 1.5})
    xyz = scan.scanner_xyz()
    projection = project(xyz, grid)
    features = compute_features(xyz, FeatureParams.model_validate({"adaptive": True}))
    cube = build_cube(scan, projection, features, ["IRZ_N3"])
    labels = label_mask(projection, scan.labels)
    folder = out / f"scan{seed}"
    palette = load_schema("mangrove3d").palette()
    return save_projected(folder, cube, projection, labels=labels, palette=palette, previews=False)


@pytest.fixture(scope="module")
def projected(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("projected")
    for seed in range(3):
        _project(root, seed)
    return root


@pytest.mark.slow
def test_train_predict_evaluate(projected: Path, tmp_path: Path, capsys) -> None:
    model = tmp_path / "model"
    code = main([
        "train", "--data", str(projected), "--members", "unet_tiny", "--stack", "IRZ_N3",
        "--out", str(model), "--epochs", "2", "--val-split", "0.34", "--tiles", "2",
        "--buffer", "8", "--batch-size", "2", "--device", "cpu", "--threads", "1",
    ])  # fmt: skip
    assert code == 0
    err = capsys.readouterr().err
    assert "random weights" in err and "unet_tiny epoch 2" in err
    report = json.loads((model / "train_report.json").read_text())
    assert len(report["train"]) == 2 and len(report["val"]) == 1
    assert (model / "unet_tiny.pt").is_file()

    pred = tmp_path / "pred"
    assert main(["predict", "--model", str(model), "--data", str(projected), "--out", str(pred),
                 "--device", "cpu"]) == 0  # fmt: skip
    one = pred / "scan0"
    for name in ("pseudo_label.png", "mi.npy", "entropy.npy", "confidence.npy",
                 "expected_entropy.npy", "member_labels.npy", "previews/mi.png",
                 "previews/pseudo_label.png", "previews/member_unet_tiny.png"):  # fmt: skip
        assert (one / name).is_file(), name
    label = read_png(one / "pseudo_label.png")
    density = np.load(projected / "scan0" / "density.npy")
    assert label.shape == density.shape and np.array_equal(label == 0, density == 0)
    assert np.all(np.load(one / "mi.npy") == 0)  # one member: no disagreement

    capsys.readouterr()
    scores = tmp_path / "scores.json"
    assert main(["evaluate", "--pred", str(pred), "--truth", str(projected), "--json",
                 str(scores)]) == 0  # fmt: skip
    table = capsys.readouterr().out
    assert "mIoU (no Void)" in table and "| all |" in table and "Canopy" in table
    result = json.loads(scores.read_text())
    assert set(result["scans"]) == {"scan0", "scan1", "scan2"}
    assert 0 <= result["overall"]["miou_no_void"] <= 1


def test_bad_input_exits_2_with_one_line(tmp_path: Path, capsys) -> None:
    code = main(["train", "--data", str(tmp_path), "--members", "nope", "--stack", "IRZ",
                 "--out", str(tmp_path / "m")])  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert code == 2 and "unknown ensemble member 'nope'" in err and "\n" not in err
    code = main(["train", "--data", str(tmp_path / "none"), "--members", "unet_tiny", "--stack",
                 "IRZ", "--out", str(tmp_path / "m")])  # fmt: skip
    assert code == 2 and "data folder not found" in capsys.readouterr().err
    code = main(["predict", "--model", str(tmp_path), "--data", str(tmp_path), "--out",
                 str(tmp_path / "p")])  # fmt: skip
    assert code == 2 and "no member checkpoint" in capsys.readouterr().err
