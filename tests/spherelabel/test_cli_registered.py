"""Real scans as users have them, through ``info`` and ``project``: registered coordinates (the
scanner estimated, or given for a merged plot), the grid's extent and steps, off-grid points
reported, foreign label ids remapped, and a projected folder that carries its class schema."""

from __future__ import annotations

import json
from pathlib import Path

import laspy
import numpy as np
import pytest
from plyfile import PlyData, PlyElement

from app.main import main
from spherelabel.io import read_scan, write_scan
from spherelabel.projected import load_projected
from spherelabel.scan import Scan
from spherelabel.scanner_pose import HINT
from spherelabel.schemas import load_schema, scans_schema
from spherelabel.synthetic import SynthParams, generate_plot, generate_scan
from tests.conftest import shared_file

from .test_scanner_pose import COARSE, UTM, registered

FAST = ["--step", "1", "--stack", "IRZ", "--radius", "0.3", "--no-previews"]
STATIONS = np.array([[0.0, 0.0], [8.0, 4.0]])


def _run(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = main(args)
    out, err = capsys.readouterr()
    return code, out, err


def _fails(args: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    code, _, err = _run(args, capsys)
    assert code == 2, err
    assert err.count("\n") == 1 and err.startswith(f"spherelabel {args[0]}: error:"), err
    return err


@pytest.fixture(scope="module")
def merged_ply(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A labelled forest plot from two tripods, merged in UTM and written as PLY with no pose."""
    scans = generate_plot("forest", 5, STATIONS, SynthParams(**COARSE, offset=tuple(UTM)))
    plot = Scan(
        xyz=np.concatenate([s.world_xyz() - UTM for s in scans]),
        offset=UTM,
        labels=np.concatenate([s.labels for s in scans]),
        schema="forestsemantic",
        name="plot",
    )
    return write_scan(plot, tmp_path_factory.mktemp("plot") / "plot.ply")


def test_a_merged_plot_needs_a_scanner_position(
    merged_ply: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "refused"
    err = _fails(["project", str(merged_ply), "--out", str(out), *FAST], capsys)
    assert "merged plot" in err and err.rstrip().endswith(HINT)
    assert not out.exists() or not (out / "manifest.json").exists()  # nothing half-written
    err = _fails(["info", str(merged_ply)], capsys)
    assert "--scanner-position" in err


def test_a_pseudo_scan_from_a_chosen_position_keeps_hidden_points(
    merged_ply: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    station = UTM + [STATIONS[1][0], STATIONS[1][1], 0.0]
    out = tmp_path / "pseudo"
    given = ",".join(f"{v:.3f}" for v in station)
    code, stdout, err = _run(
        ["project", str(merged_ply), "--out", str(out), *FAST, "--scanner-position", given], capsys
    )
    assert code == 0, err
    assert "given" in stdout
    loaded = load_projected(out)
    source = loaded.manifest["source"]
    assert source["pose_provenance"] == "given"
    np.testing.assert_allclose(np.array(source["pose"])[:3, 3], station, atol=1e-3)
    scan = read_scan(merged_ply)
    # every point keeps its pixel (the auto zenith range covers them all), also the ones hidden
    # from this position behind nearer ones: back-projection labels them through pixel.npy
    assert (loaded.pixel[:, 0] >= 0).all() and len(loaded.pixel) == len(scan)
    assert loaded.density.sum() == len(scan) > loaded.valid.sum()
    assert loaded.manifest["off_grid"]["off_grid"] == 0
    assert loaded.valid.mean() > 0.3  # a sensible panorama, not one pixel
    assert loaded.labels is not None and (loaded.labels[loaded.valid] != 0).mean() > 0.5


def test_a_registered_scan_is_estimated_and_reported(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    scanner = np.array([512_800.5, 6_543_010.25, 41.0])
    scan = generate_scan("urban", 2, SynthParams(**COARSE))
    path = write_scan(registered(scan.scanner_xyz(), scanner, yaw_deg=200.0), tmp_path / "r.laz")
    code, stdout, err = _run(["info", str(path), "--json"], capsys)
    assert code == 0, err
    (info,) = json.loads(stdout)["scans"]
    assert info["pose_provenance"] == "estimated"
    assert np.linalg.norm(np.array(info["scanner_position"]) - scanner) < 0.25
    assert info["pose_estimate"]["convincing"] and info["pose_estimate"]["seconds"] > 0
    assert info["range_m"]["max"] < 60  # ranges from the scanner, not from the UTM origin
    code, stdout, _ = _run(["info", str(path)], capsys)
    assert code == 0 and "estimated from the points in" in stdout
    out = tmp_path / "proj"
    code, stdout, err = _run(["project", str(path), "--out", str(out), *FAST], capsys)
    assert code == 0, err
    manifest = load_projected(out).manifest
    assert manifest["source"]["pose_provenance"] == "estimated"
    assert manifest["source"]["pose_estimate"]["convincing"]
    assert manifest["valid_pixels"] > 10_000


def test_the_riegl_scan_in_utm_through_info(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    riegl = read_scan(shared_file("tls/rtls_riegl_vz400i_single_scan.laz"))
    path = write_scan(registered(riegl.scanner_xyz(), UTM), tmp_path / "utm.laz")
    code, stdout, err = _run(["info", str(path), "--json"], capsys)
    assert code == 0, err
    (info,) = json.loads(stdout)["scans"]
    assert info["pose_provenance"] == "estimated"
    assert np.linalg.norm(np.array(info["scanner_position"]) - UTM) < 0.2
    given = ",".join(str(v) for v in UTM)
    code, stdout, _ = _run(["info", str(path), "--json", "--scanner-position", given], capsys)
    (info,) = json.loads(stdout)["scans"]
    assert code == 0 and info["pose_provenance"] == "given" and info["pose_estimate"] is None


def test_kitti_grid_steps_and_range(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    kitti = shared_file("semantickitti/000000.bin")
    grid = ["--step-v", "0.4", "--step-h", "0.2", "--stack", "IRZ", "--no-previews"]
    out = tmp_path / "kitti"
    args = ["project", str(kitti), "--out", str(out), *grid, "--radius", "0.5"]
    code, stdout, err = _run([*args, "--zenith", "85,120"], capsys)
    assert code == 0, err
    m = load_projected(out).manifest
    assert m["grid"]["step_v_deg"] == 0.4 and m["grid"]["step_h_deg"] == 0.2
    assert m["shape"][1:] == [88, 1800]
    assert m["off_grid"]["off_grid"] == 0 and "outside the zenith range" not in stdout
    assert m["source"]["pose_provenance"] == "file"
    code, stdout, err = _run([*args, "--zenith", "90,120"], capsys)
    assert code == 0, err
    off = load_projected(out).manifest["off_grid"]
    assert off["above"] > 1000 and off["below"] == 0
    assert f"{off['off_grid']:,} points" in stdout and "--zenith" in stdout


def test_overhead_canopy_is_kept_by_the_auto_range(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    scan = generate_scan("forest", 4, SynthParams(**COARSE, zenith_min_deg=0.0))
    path = write_scan(scan, tmp_path / "canopy.npz")
    out = tmp_path / "auto"
    code, stdout, err = _run(["project", str(path), "--out", str(out), *FAST], capsys)
    assert code == 0, err
    m = load_projected(out).manifest
    assert m["grid"]["zenith_min_deg"] < 5 and m["off_grid"]["off_grid"] == 0
    code, stdout, err = _run(
        ["project", str(path), "--out", str(out), *FAST, "--zenith", "paper"], capsys
    )
    assert code == 0, err
    off = load_projected(out).manifest["off_grid"]
    assert off["above"] > 0.05 * len(scan) and off["fraction"] == off["off_grid"] / len(scan)
    assert "above 45°" in stdout and "fell outside the zenith range 45–180°" in stdout


@pytest.mark.parametrize("zenith", ["up", "100,90", "0,181", "1,2,3"])
def test_bad_zenith_exits_2(
    zenith: str, merged_ply: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    args = ["project", str(merged_ply), "--out", str(tmp_path), "--zenith", zenith]
    err = _fails([*args, "--scanner-position", ",".join(str(v) for v in UTM)], capsys)
    assert "--zenith" in err


def test_bad_scanner_position_exits_2(
    merged_ply: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    err = _fails(["info", str(merged_ply), "--scanner-position", "1,2"], capsys)
    assert "three finite numbers" in err
    err = _fails(["info", str(merged_ply), "--scanner-position", "0,0,0"], capsys)
    assert "km from the points" in err


def _foreign_ply(path: Path) -> Path:
    """1,000 points around the origin with a lab's own label ids, as another tool writes it."""
    rng = np.random.default_rng(3)
    table = np.empty(1000, dtype=[("x", "f4"), ("y", "f4"), ("z", "f4"), ("label", "i4")])
    for axis in "xyz":
        table[axis] = rng.uniform(-10, 10, 1000)
    table["label"] = np.repeat([1000, 2000, 3000, 2000], 250)
    PlyData([PlyElement.describe(table, "vertex")], text=True).write(str(path))
    return path


def test_foreign_label_ids_are_refused_then_remapped(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    ply = _foreign_ply(tmp_path / "lab.ply")
    err = _fails(["info", str(ply)], capsys)
    assert "label ids [1000, 2000, 3000]" in err and "1,000 points" in err
    assert "--label-map" in err
    mapping = tmp_path / "map.toml"
    mapping.write_text('1000 = 2\n2000 = "ground"\n3000 = 255\n')  # class names work too
    code, stdout, err = _run(
        ["info", str(ply), "--json", "--schema", "forestsemantic", "--label-map", str(mapping)],
        capsys,
    )
    assert code == 0, err
    (info,) = json.loads(stdout)["scans"]
    assert info["labels"]["classes"] == {"Ground": 500, "Trunk": 250}
    assert info["labels"]["unlabelled"] == 250
    partial = tmp_path / "partial.csv"
    partial.write_text("source,target\n1000,1\n")
    err = _fails(["info", str(ply), "--label-map", str(partial)], capsys)
    assert "label ids [2000, 3000] are not in the label map; 750 points hold them" in err


def _user_schema(path: Path) -> Path:
    path.write_text(
        'name = "lab_forest"\nvoid = 0\n[source_map]\n1000 = 1\n2000 = 2\n3000 = 255\n'
        + "".join(
            f'[[classes]]\nid = {i}\nname = "{n}"\ncolor = "{c}"\n'
            for i, (n, c) in enumerate(
                [("Void", "#000000"), ("Stem", "#8b4513"), ("Ground", "#a0a0a0")]
            )
        )
    )
    return path


def test_a_user_schema_with_a_source_map_travels_with_the_folder(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    ply = _foreign_ply(tmp_path / "lab.ply")
    schema_file = _user_schema(tmp_path / "lab_forest.toml")
    code, stdout, err = _run(["info", str(ply), "--schema", str(schema_file)], capsys)
    assert code == 0, err  # a schema file no longer fails on reloading it by name
    assert "schema lab_forest: Stem 250; Ground 500; not labelled 250" in stdout
    out = tmp_path / "proj"
    code, _, err = _run(
        ["project", str(ply), "--out", str(out), *FAST, "--schema", str(schema_file)], capsys
    )
    assert code == 0, err
    loaded = load_projected(out)
    assert (out / "schema.json").is_file() and "schema.json" in loaded.manifest["files"]
    stored = load_schema(out / "schema.json")
    assert stored.name == "lab_forest" and stored.names == ["Void", "Stem", "Ground"]
    assert scans_schema([loaded.manifest]) == stored  # what train/simulate use without --schema
    assert scans_schema([loaded.manifest], "mangrove3d").name == "mangrove3d"


def test_las_classification_codes_as_labels(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rng = np.random.default_rng(5)
    las = laspy.LasData(laspy.LasHeader(version="1.4", point_format=6))
    xyz = rng.uniform(-10, 10, (900, 3))
    las.x, las.y, las.z = xyz.T
    las.classification = np.repeat(np.array([2, 5, 6], dtype=np.uint8), 300)  # ASPRS codes
    path = tmp_path / "asprs.las"
    las.write(str(path))
    err = _fails(["info", str(path), "--schema", "mangrove3d"], capsys)  # ids 0..5
    assert "label ids [6] are not in schema 'mangrove3d'" in err and "300 points" in err
    mapping = tmp_path / "asprs.csv"
    mapping.write_text("2,1\n5,255\n6,2\n")
    args = ["info", str(path), "--json", "--labels", "classification", "--label-map", str(mapping)]
    code, stdout, err = _run(args, capsys)
    assert code == 0, err
    (info,) = json.loads(stdout)["scans"]
    assert info["labels"]["classes"] == {"1": 300, "2": 300} and info["labels"]["unlabelled"] == 300
    code, stdout, _ = _run(["info", str(path), "--json", "--labels", "none"], capsys)
    assert code == 0 and json.loads(stdout)["scans"][0]["labels"] is None
    err = _fails(["info", str(path), "--labels", "no_such_dim"], capsys)
    assert "no per-point 'no_such_dim'" in err


def test_export_reads_given_poses_and_label_maps_back(
    merged_ply: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from spherelabel.export import open_cloud

    given = ",".join(str(v) for v in UTM + [0.0, 0.0, 0.0])
    out = tmp_path / "plot"
    assert (
        main(["project", str(merged_ply), "--out", str(out), *FAST, "--scanner-position", given])
        == 0
    )
    cloud = open_cloud(out)  # re-reads the file and re-projects it from the manifest's pose
    assert cloud.scan.pose_provenance == "given" and cloud.scan.labels is not None
    ply = _foreign_ply(tmp_path / "lab.ply")
    mapping = tmp_path / "map.toml"
    mapping.write_text('1000 = 2\n2000 = "ground"\n3000 = 255\n')
    lab = tmp_path / "lab"
    args = ["--schema", "forestsemantic", "--label-map", str(mapping)]
    assert main(["project", str(ply), "--out", str(lab), *FAST, *args]) == 0
    capsys.readouterr()
    cloud = open_cloud(lab)
    assert cloud.scan.labels is not None
    assert np.bincount(cloud.scan.labels, minlength=256)[[1, 2, 255]].tolist() == [500, 250, 250]
    assert cloud.schema.name == "forestsemantic"


@pytest.mark.parametrize("suffix", [".npz", ".csv"])
def test_npz_and_text_labels_are_remapped_too(
    suffix: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rng = np.random.default_rng(8)
    xyz = rng.uniform(-10, 10, (600, 3))
    ids = np.repeat([1000, 2000, 3000], 200)
    path = tmp_path / f"lab{suffix}"
    if suffix == ".npz":
        np.savez(path, xyz=xyz, labels=ids)
    else:
        rows = "\n".join(
            f"{x:.3f},{y:.3f},{z:.3f},{i}" for (x, y, z), i in zip(xyz, ids, strict=True)
        )
        path.write_text("x,y,z,label\n" + rows + "\n")
    err = _fails(["info", str(path)], capsys)
    assert "label ids [1000, 2000, 3000]" in err
    mapping = tmp_path / "map.csv"
    mapping.write_text("1000,1\n2000,2\n3000,255\n")
    code, stdout, err = _run(["info", str(path), "--json", "--label-map", str(mapping)], capsys)
    assert code == 0, err
    (info,) = json.loads(stdout)["scans"]
    assert info["labels"]["classes"] == {"1": 200, "2": 200} and info["labels"]["unlabelled"] == 200
