"""Export of labelled clouds and refined masks from projected scans; round trips through readers."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from app.main import main
from spherelabel.export import current_mask, export_projected, open_cloud, projected_folders
from spherelabel.io import read_scan, write_scan
from spherelabel.refine import RefineParams, reproject
from spherelabel.render import read_png, write_png
from spherelabel.schemas import load_schema
from spherelabel.synthetic import SynthParams, generate_scan

QUICK = RefineParams(rf_trees=8, rf_n_jobs=1, rf_max_per_class=2000)


def make_projected(root: Path, seeds: tuple[int, ...] = (0, 1)) -> Path:
    """Synthetic scans (beams 1°) written as PLY and projected on a 2° grid: ``root/data``."""
    data = root / "data"
    (root / "scans").mkdir(parents=True, exist_ok=True)
    for seed in seeds:
        scan = generate_scan("mangrove", seed, SynthParams(step_v_deg=1.0, step_h_deg=1.0))
        path = write_scan(scan, root / "scans" / f"plot{seed}.ply")
        args = ["project", str(path), "--out", str(data / f"plot{seed}"), "--step", "2.0"]
        assert main([*args, "--stack", "IRZ", "N3", "--no-previews"]) == 0
    return data


@pytest.fixture(scope="module")
def projected(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_projected(tmp_path_factory.mktemp("export"))


def test_open_cloud_reads_the_points_back(projected: Path) -> None:
    folders = projected_folders(projected)
    assert [f.name for f in folders] == ["plot0", "plot1"]
    cloud = open_cloud(folders[0])
    assert cloud.grid.shape == (68, 180)
    assert np.array_equal(cloud.projection.pixel, cloud.projected.pixel)
    mask, own = current_mask(cloud), cloud.projected.labels
    assert mask is not None and own is not None and np.array_equal(mask, own)


def test_stage1_features_are_persisted_and_reused(projected: Path) -> None:
    from spherelabel.features import FeatureParams, compute_features
    from spherelabel.projected import POINT_FEATURES, load_point_features

    folder = projected_folders(projected)[0]
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["files"][POINT_FEATURES]["columns"][:3] == ["nx", "ny", "nz"]
    stored = load_point_features(folder)
    cloud = open_cloud(folder)
    assert stored is not None and len(stored) == len(cloud.scan)
    fresh = compute_features(cloud.scan.scanner_xyz(), FeatureParams(**manifest["features"]))
    assert np.array_equal(stored.valid, fresh.valid)
    assert np.allclose(stored.eigenvalues, fresh.eigenvalues, equal_nan=True)
    assert np.array_equal(stored.neighbor_count, fresh.neighbor_count)
    assert cloud.stage1_features() is cloud.stage1_features() and not cloud.notes  # loaded once


def test_ply_export_round_trips_labels_colours_and_masks(projected: Path, tmp_path: Path) -> None:
    records = export_projected(projected, tmp_path, fmt="ply", refine_params=QUICK)
    assert [r.name for r in records] == ["plot0", "plot1"] and not any(r.skipped for r in records)
    schema = load_schema("mangrove3d")
    for rec in records:
        names = {p.name for p in rec.files}
        assert names == {
            f"{rec.name}.ply",
            f"{rec.name}_refined.png",
            f"{rec.name}_refined_color.png",
            f"{rec.name}_diff.png",
            f"{rec.name}_stage3.json",
        }
        cloud = open_cloud(projected / rec.name)
        back = read_scan(tmp_path / f"{rec.name}.ply")
        assert back.labels is not None and len(back) == len(cloud.scan)
        assert np.allclose(back.world_xyz(), cloud.scan.world_xyz(), atol=1e-4)
        assert back.intensity is not None and cloud.scan.intensity is not None
        assert np.allclose(back.intensity, cloud.scan.intensity)
        refined = read_png(tmp_path / f"{rec.name}_refined.png")
        assert np.array_equal(refined, reproject(back.labels, cloud.projection))
        colour = read_png(tmp_path / f"{rec.name}_refined_color.png")
        has = refined != 0
        assert np.array_equal(colour[has], schema.palette()[refined[has]])
        report = json.loads((tmp_path / f"{rec.name}_stage3.json").read_text())
        assert report["params"]["refine"]["rf_trees"] == 8
        assert sum(report["histogram_after"].values()) == len(back)
        assert report["histogram_after"]["Canopy"] == int(np.count_nonzero(back.labels == 3))
        truth = cloud.scan.labels
        assert truth is not None and np.mean(back.labels == truth) > 0.9


@pytest.mark.parametrize("fmt", ["las", "laz"])
def test_las_export_holds_the_classification(projected: Path, tmp_path: Path, fmt: str) -> None:
    import laspy

    export_projected(projected / "plot1", tmp_path, fmt=fmt, refine_params=QUICK)  # type: ignore[arg-type]
    las = laspy.read(tmp_path / f"plot1.{fmt}")
    refined = read_png(tmp_path / "plot1_refined.png")
    back = read_scan(tmp_path / f"plot1.{fmt}")
    assert back.labels is not None
    assert np.array_equal(np.asarray(las.classification), back.labels)
    cloud = open_cloud(projected / "plot1")
    assert np.array_equal(reproject(back.labels, cloud.projection), refined)


def test_masks_folder_and_missing_masks(projected: Path, tmp_path: Path) -> None:
    masks = tmp_path / "masks"
    cloud = open_cloud(projected / "plot0")
    painted = np.where(cloud.projected.valid, 1, 0).astype(np.uint8)  # everything "ground"
    write_png(masks / "plot0.png", painted)
    records = export_projected(projected, tmp_path / "out", masks_dir=masks, refine_params=QUICK)
    assert records[1].skipped == "no label mask"
    back = read_scan(tmp_path / "out" / "plot0.ply")
    assert back.labels is not None and set(np.unique(back.labels)) <= {0, 1, 255}


def test_cli_export(projected: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "cli"
    args = ["export", "--data", str(projected), "--out", str(out), "--no-rf", "--sphere-step", "2"]
    assert main(args) == 0
    assert "plot0: plot0.ply" in capsys.readouterr().out
    assert (out / "plot1_refined.png").is_file()
    sphere = json.loads((out / "plot1_stage3.json").read_text())["virtual_sphere"]
    assert sphere["grid_points"] == 68 * 180 and 0 < sphere["sphere_points"] <= 68 * 180
    assert sphere["size_ratio"] == pytest.approx(sphere["scan_points"] / sphere["sphere_points"])
    assert read_scan(out / "plot1_sphere.ply").rgb is not None
    assert main(["export", "--data", str(tmp_path / "nothing"), "--out", str(out)]) == 2
    assert "data folder not found" in capsys.readouterr().err
    assert main(["export", "--data", str(projected), "--out", str(out), "--knn-k", "0"]) == 2
    assert "--knn-k" in capsys.readouterr().err
    assert main([*args[:5], "--sphere-step", "-1"]) == 2
    with pytest.raises(SystemExit) as exc:
        main(["export", "--data", str(projected), "--out", str(out), "--format", "e57"])
    assert exc.value.code == 2
