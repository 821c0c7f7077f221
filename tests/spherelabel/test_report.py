"""``spherelabel report``: every section, valid PNGs, plausible numbers, folder inputs.

The tests on the real workspace (two synthetic scans projected from files, predictions, a Stage-3
export) are slow: building it takes ~20 s, mostly compiling the feature kernels.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from app.main import main
from spherelabel.cli.project import project_one
from spherelabel.errors import ConfigError
from spherelabel.features import FeatureParams
from spherelabel.io import read_scan, write_scan
from spherelabel.maps import MapParams
from spherelabel.progress import no_progress
from spherelabel.projected import load_projected
from spherelabel.projection import GridParams
from spherelabel.render import write_png
from spherelabel.report.dataset import binned, class_counts, pixel_density
from spherelabel.report.effort import read_events, summarise
from spherelabel.report.html import table, top_ranks
from spherelabel.report.sections import SECTIONS
from spherelabel.stacks import resolve_all
from spherelabel.synthetic import SynthParams, generate_scan
from spherelabel.uncertainty import ensemble_stats

STEP = 2.0
EVENTS_CSV = """scan,user,pixels_changed,active_seconds,tool
synth_mangrove_0000,alice,1200,60.5,brush
synth_mangrove_0000,bob,300,20,fill
synth_mangrove_0001,alice,800,45,brush
"""


def _predict(truth: np.ndarray, void: np.ndarray, seed: int) -> object:
    """Three noisy members around the truth, as the ensemble's outputs would be."""
    rng = np.random.default_rng(seed)
    k = 6
    onehot = np.eye(k, dtype=np.float32)[np.clip(truth, 0, k - 1)].transpose(2, 0, 1)
    members = []
    for _ in range(3):
        logits = rng.normal(0, 1.0, onehot.shape).astype(np.float32) + 2.0 * onehot
        e = np.exp(logits - logits.max(0))
        members.append(e / e.sum(0))
    return ensemble_stats(np.stack(members), void)


@pytest.fixture(scope="module")
def workspace(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two projected synthetic scans (2° grid) from files, predictions, Stage-3 export, events."""
    from spherelabel.export import export_projected

    root = tmp_path_factory.mktemp("report")
    grid = GridParams(step_v_deg=STEP, step_h_deg=STEP)
    for i in range(2):
        scan = generate_scan("mangrove", i, SynthParams(step_v_deg=STEP, step_h_deg=STEP * 0.9))
        (root / "scans").mkdir(exist_ok=True)
        scan = read_scan(write_scan(scan, root / "scans" / f"{scan.name}.npz"))
        project_one(
            scan,
            root / "data" / scan.name,
            grid=grid,
            fparams=FeatureParams(adaptive=True),
            mparams=MapParams(),
            stacks=resolve_all(["IRZ", "N3", "CAP"]),
            checksum=None,
            schema=None,
            previews=False,
            progress=no_progress,
        )
        projected = load_projected(root / "data" / scan.name)
        assert projected.labels is not None
        stats = _predict(projected.labels, ~projected.valid, i)
        pred = root / "pred" / scan.name
        pred.mkdir(parents=True)
        write_png(pred / "pseudo_label.png", stats.pseudo_label)  # type: ignore[attr-defined]
        for key, attr in (
            ("mi", "mutual_info"),
            ("entropy", "entropy"),
            ("confidence", "confidence"),
        ):
            np.save(pred / f"{key}.npy", getattr(stats, attr))
        write_png(root / "masks" / f"{scan.name}.png", stats.pseudo_label)  # type: ignore[attr-defined]
    export_projected(root / "data", root / "refined", masks_dir=root / "masks")
    (root / "events.csv").write_text(EVENTS_CSV)
    return root


@pytest.mark.slow
def test_full_report_has_every_section_and_valid_images(workspace: Path) -> None:
    out = workspace / "report"
    code = main(
        [
            "report",
            "--data",
            str(workspace / "data"),
            "--pred",
            str(workspace / "pred"),
            "--refined",
            str(workspace / "refined"),
            "--events",
            str(workspace / "events.csv"),
            "--out",
            str(out),
            "--roughness-radius",
            "0.3",
        ]
    )
    assert code == 0
    page = (out / "index.html").read_text()
    for anchor, title in SECTIONS:
        assert f'<section id="{anchor}"><h2>{title}</h2>' in page
    assert "pass --" not in page  # every input given: no section is missing its data
    images = sorted((out / "img").glob("*.png"))
    names = {p.name for p in images}
    assert {
        "class_counts.png",
        "density_range_height.png",
        "roughness.png",
        "correlation.png",
        "confusion.png",
        "pr_curve.png",
        "calibration.png",
        "refinement_histogram.png",
        "effort.png",
    } <= names
    assert any(n.startswith("density_map_") for n in names)
    for path in images:
        with Image.open(path) as img:
            img.verify()
            assert img.format == "PNG"
        assert f'src="img/{path.name}"' in page

    numbers = json.loads((out / "report.json").read_text())
    counts = numbers["dataset"]["class_counts"]
    pixels = sum(r["pixels_with_points"] for r in numbers["overview"]["scans"])
    assert sum(counts["pixels"][1:]) == pixels  # every pixel with a return has a non-Void class
    assert sum(counts["points"]) == sum(r["points"] for r in numbers["overview"]["scans"])
    rough = numbers["dataset"]["roughness"]
    assert {r["class"] for r in rough} >= {"Ground & Water", "Stem", "Canopy"}
    for r in rough:
        if r["median_cm"] is not None:
            assert 0 <= r["q25_cm"] <= r["median_cm"] <= r["q75_cm"] <= r["p95_cm"] < 100
    seg = numbers["segmentation"]["overall"]
    assert 0.5 < seg["miou"] <= 1 and 0 < seg["oacc"] <= 1
    for curve in numbers["uncertainty"].values():
        assert 0 <= curve["auprc"] <= 1
    assert 0 <= numbers["calibration"]["ece"] <= 1
    ref = numbers["refinement"]
    assert sum(ref["histogram_before"].values()) == sum(ref["histogram_after"].values())
    assert ref["scores_after"]["miou"] is not None
    effort = numbers["effort"]
    assert effort["pixels"] == 2300 and math.isclose(effort["active_s"], 125.5)
    assert [u["user"] for u in effort["per_user"]] == ["alice", "bob"]
    corr = numbers["correlation"]
    assert len(corr["channels"]) == 9 and np.allclose(np.diag(corr["matrix"]), 1.0)


@pytest.mark.slow
def test_report_from_data_alone_names_the_missing_inputs(workspace: Path, tmp_path: Path) -> None:
    code = main(
        ["report", "--data", str(workspace / "data"), "--out", str(tmp_path), "--no-points"]
    )
    assert code == 0
    page = (tmp_path / "index.html").read_text()
    for anchor, _ in SECTIONS:
        assert f'<section id="{anchor}">' in page
    assert "pass --pred DIR" in page and "pass --refined DIR" in page
    assert "pass --events FILE" in page and "unavailable for" in page
    assert (tmp_path / "img" / "density_range_height.png").is_file()


@pytest.mark.slow
def test_bad_inputs_exit_2_with_one_line(
    tmp_path: Path, workspace: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["report", "--data", str(tmp_path / "none"), "--out", str(tmp_path)]) == 2
    assert (
        main(
            [
                "report",
                "--data",
                str(workspace / "data"),
                "--events",
                str(tmp_path / "x.csv"),
                "--out",
                str(tmp_path),
            ]
        )
        == 2
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(line.startswith("spherelabel report: error:") for line in err)


def test_events_from_json_and_csv(tmp_path: Path) -> None:
    csv_path = tmp_path / "events.csv"
    csv_path.write_text(EVENTS_CSV)
    json_path = tmp_path / "events.json"
    json_path.write_text(
        json.dumps(
            {
                "events": [
                    {"scan_id": 7, "user_id": 3, "pixels_changed": 10, "active_seconds": 6.0},
                    {"scan_id": 7, "pixels_changed": 5, "active_seconds": 0},
                ]
            }
        )
    )
    by_scan = summarise(read_events(csv_path), "scan")
    assert [s["pixels"] for s in by_scan] == [1500, 800]
    assert math.isclose(by_scan[0]["pixels_per_min"], 1500 / (80.5 / 60))
    by_user = summarise(read_events(json_path), "user")
    assert [(u["user"], u["pixels"]) for u in by_user] == [("3", 10), ("unknown", 5)]
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps([{"scan": "a", "pixels_changed": "many", "active_seconds": 1}]))
    with pytest.raises(ConfigError, match="event 1"):
        read_events(bad)


def test_top_three_shading() -> None:
    assert top_ranks([0.5, 0.9, None, 0.7, 0.9, 0.1]) == [3, 1, 0, 2, 1, 0]
    assert top_ranks([3.0, 1.0, 2.0, 4.0], higher_better=False) == [3, 1, 2, 0]
    html = table(
        ["stack", "mIoU"], [["a", 0.5], ["b", 0.8], ["c", 0.6], ["d", 0.1]], ranked={1: True}
    )
    assert '<td class="top1">0.800</td>' in html and '<td class="top3">0.500</td>' in html
    assert "<td>0.100</td>" in html


def test_density_statistics() -> None:
    truth = np.array([[0, 1, 1], [2, 255, 1]], np.uint8)
    assert class_counts(truth, 3).tolist() == [1, 3, 1, 1]
    b = binned(np.array([0.0, 0.1, 0.9, 1.0]), np.array([1.0, 3.0, 10.0, 20.0]), bins=2)
    assert b.count.tolist() == [2, 2] and b.median.tolist() == [2.0, 15.0]


@pytest.mark.slow
def test_pixel_density_is_points_per_square_metre(workspace: Path) -> None:
    projected = load_projected(next((workspace / "data").iterdir()))
    grid = GridParams.model_validate(projected.manifest["grid"])
    d = pixel_density(projected, grid)
    assert d.density.size == int(projected.valid.sum())
    # a pixel of solid angle ~ step² sin(zenith) at range r covers r² of it
    assert np.all(d.density > 0) and np.all(np.abs(d.height_m) <= d.range_m + 1e-6)
