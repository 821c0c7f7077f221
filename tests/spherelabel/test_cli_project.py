"""``spherelabel project`` end to end, the project folder (save/load), bad input -> exit 2."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from app.main import main
from spherelabel.errors import ScanReadError
from spherelabel.io import read_scan, write_scan
from spherelabel.maps import label_mask
from spherelabel.projected import load_projected
from spherelabel.projection import GridParams, project
from spherelabel.render import read_png
from spherelabel.scan import Scan
from spherelabel.stacks import ALL_STACKS, GROUPS
from tests.conftest import shared_file
from tests.spherelabel.test_maps import ray_cast_scene

FILES = ["cube.npy", "manifest.json", "winner.npy", "pixel.npy", "density.npy", "range.npy"]
FAST = ["--step", "2", "--zenith", "paper", "--radius", "0.4"]


@pytest.fixture(scope="module")
def scene_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("scan") / "scene.npz"
    write_scan(ray_cast_scene(step_deg=1.0), path)
    return path


@pytest.fixture(scope="module")
def projected(scene_file: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("out") / "scene"
    assert main(["project", str(scene_file), "--out", str(out), *FAST]) == 0
    return out


def test_project_writes_every_file(projected: Path) -> None:
    for name in [*FILES, "labels.png", "correlation.json"]:
        assert (projected / name).is_file(), name
    previews = {p.stem for p in (projected / "previews").glob("*.png")}
    channels = {c for g in GROUPS.values() for c in g}
    assert set(ALL_STACKS) | channels | {"density", "labels"} <= previews
    assert not [p for p in projected.rglob(".*")]  # no temporary file left behind


def test_project_folder_loads_back_consistently(projected: Path, scene_file: Path) -> None:
    scan = read_scan(scene_file)
    grid = GridParams(step_v_deg=2.0, step_h_deg=2.0)
    proj = project(scan.scanner_xyz(), grid)
    loaded = load_projected(projected)
    assert loaded.cube.data.shape == (21, *grid.shape) and loaded.cube.data.dtype == np.float32
    np.testing.assert_array_equal(loaded.winner, proj.winner)
    np.testing.assert_array_equal(loaded.pixel, proj.pixel)
    np.testing.assert_array_equal(loaded.density, proj.density)
    np.testing.assert_array_equal(loaded.range, proj.winner_range)
    assert loaded.labels is not None and loaded.labels.dtype == np.uint8
    assert scan.labels is not None
    np.testing.assert_array_equal(loaded.labels, label_mask(proj, scan.labels))
    assert np.all(loaded.labels[~loaded.valid] == 0)
    assert loaded.cube.stack("IRZ_N3_CAP").shape == (9, *grid.shape)
    m = loaded.manifest
    assert m["grid"]["step_v_deg"] == 2.0 and m["features"]["radius"] == 0.4
    assert len(m["source"]["sha256"]) == 64 and m["source"]["file"].endswith("scene.npz")
    assert m["maps"]["aggregate"] == "winner"


def test_correlation_json_and_label_preview(projected: Path) -> None:
    corr = json.loads((projected / "correlation.json").read_text())
    matrix = np.array(corr["matrix"])
    assert matrix.shape == (len(corr["channels"]),) * 2
    np.testing.assert_allclose(matrix, matrix.T)
    np.testing.assert_array_equal(np.diag(matrix), 1.0)
    preview = read_png(projected / "previews" / "labels.png")
    labels = read_png(projected / "labels.png")
    assert preview.shape == (*labels.shape, 3)
    assert np.all(preview[labels == 0] == 0)
    stack = read_png(projected / "previews" / "IRZ_N3_CAP.png")
    assert stack.shape == (3 * labels.shape[0], labels.shape[1], 3)


def test_selected_stacks_and_mean(scene_file: Path, tmp_path: Path) -> None:
    out = tmp_path / "irz"
    args = ["project", str(scene_file), "--out", str(out), *FAST, "--stack", "IRZ", "n3", "--mean"]
    assert main(args) == 0
    loaded = load_projected(out)
    assert loaded.cube.channels == [*GROUPS["IRZ"], *GROUPS["N3"]]
    assert loaded.manifest["maps"]["aggregate"] == "mean"
    assert {p.stem for p in (out / "previews").glob("*.png")} >= {"IRZ", "N3", "z_inv", "density"}


def test_multi_scan_file_gets_one_folder_per_scan(tmp_path: Path) -> None:
    scan = ray_cast_scene(step_deg=2.0)
    lines = []
    for shift in (0.0, 0.5):  # two PTX scans, each in its own frame (identity pose)
        pts = scan.xyz + np.float32(shift)
        lines += [str(len(pts)), "1", "0 0 0", "1 0 0", "0 1 0", "0 0 1"]
        lines += ["1 0 0 0", "0 1 0 0", "0 0 1 0", "0 0 0 1"]
        lines += [f"{x:.4f} {y:.4f} {z:.4f} 0.5" for x, y, z in pts]
    ptx = tmp_path / "two.ptx"
    ptx.write_text("\n".join(lines) + "\n")
    out = tmp_path / "out"
    assert main(["project", str(ptx), "--out", str(out), "--step", "3", "--stack", "IRZ"]) == 0
    folders = sorted(p.name for p in out.iterdir())
    assert len(folders) == 2
    for name in folders:
        assert load_projected(out / name).labels is None  # PTX has no labels
        assert not (out / name / "labels.png").exists()


def _fails(args: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    code = main(args)
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.count("\n") == 1 and err.startswith("spherelabel project: error:"), err
    return err


def test_unknown_stack_exits_2_naming_the_codes(
    scene_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    err = _fails(["project", str(scene_file), "--out", str(tmp_path), "--stack", "IRZ_XYZ"], capsys)
    assert "XYZ" in err and "IRZ_raw" in err and "MNF" in err


@pytest.mark.parametrize("step", ["0", "-1", "7", "0.01"])
def test_bad_step_exits_2(
    step: str, scene_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    _fails(["project", str(scene_file), "--out", str(tmp_path), "--step", step], capsys)


def test_unreadable_files_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _fails(["project", str(tmp_path / "missing.laz"), "--out", str(tmp_path / "o")], capsys)
    junk = tmp_path / "junk.ply"
    junk.write_bytes(b"\x00\x01 not a ply file")
    _fails(["project", str(junk), "--out", str(tmp_path / "o")], capsys)


def test_empty_grid_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    sky = np.array([[0.1, 0.0, 5.0], [0.0, 0.2, 6.0], [-0.1, 0.1, 4.0]], np.float32)  # zenith < 45°
    path = write_scan(Scan(xyz=sky, name="sky"), tmp_path / "sky.npz")
    out = str(tmp_path / "o")
    grid = ["--step", "5", "--zenith", "paper", "--scanner-position", "0,0,0"]
    err = _fails(["project", str(path), "--out", out, *grid], capsys)
    assert "empty grid" in err and "--zenith" in err


def test_bad_radius_exits_2(
    scene_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    _fails(["project", str(scene_file), "--out", str(tmp_path), "--radius", "-0.1"], capsys)
    with pytest.raises(SystemExit) as exc:  # argparse: --radius and --adaptive exclude each other
        main(["project", str(scene_file), "--out", str(tmp_path), "--radius", "1", "--adaptive"])
    assert exc.value.code == 2


def test_incomplete_folder_is_refused(projected: Path, tmp_path: Path) -> None:
    with pytest.raises(ScanReadError, match="manifest"):
        load_projected(tmp_path)
    (tmp_path / "manifest.json").write_text((projected / "manifest.json").read_text())
    with pytest.raises(ScanReadError, match="cube.npy"):
        load_projected(tmp_path)


@pytest.mark.slow
def test_real_riegl_scan_projects_with_plausible_density(tmp_path: Path) -> None:
    laz = shared_file("tls/rtls_riegl_vz400i_single_scan.laz")
    out = tmp_path / "riegl"
    assert (
        main(
            ["project", str(laz), "--out", str(out), "--step", "0.5", "--zenith", "paper"]
            + ["--stack", "IRZ_N3_CAP"]
        )
        == 0
    )
    loaded = load_projected(out)
    h, w = loaded.density.shape
    assert (h, w) == (270, 720)
    m = loaded.manifest
    assert loaded.density.sum() == m["source"]["points_on_grid"] > 800_000
    band = loaded.density[: int((131 - 45) / 0.5)]  # the scan covers zenith 29-131 deg
    assert 0.5 < (band > 0).mean() < 0.95  # sky gaps between the crowns
    assert loaded.density[int((132 - 45) / 0.5) :].sum() == 0  # nothing below 132 deg
    assert 5 < loaded.density[loaded.density > 0].mean() < 30
    assert any("intensity" in note for note in m["notes"])  # the Riegl file has intensity 0
    cube = loaded.cube.data[:, loaded.valid]
    assert np.isfinite(cube).all() and cube.min() >= 0.01 - 1e-6
    assert loaded.labels is None
