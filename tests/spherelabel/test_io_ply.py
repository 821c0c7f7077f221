"""PLY: binary and ascii reading under the common property names, round trips, large offsets."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from plyfile import PlyData, PlyElement

from spherelabel.errors import ScanReadError
from spherelabel.io import read_scan, write_scan
from spherelabel.scan import Scan


def sample_scan(n: int = 500, offset: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> Scan:
    rng = np.random.default_rng(1)
    return Scan(
        xyz=rng.uniform(-20, 20, (n, 3)),
        offset=np.array(offset),
        intensity=rng.uniform(0, 1, n).astype(np.float32),
        rgb=rng.integers(0, 256, (n, 3), dtype=np.uint8),
        labels=rng.integers(0, 5, n).astype(np.uint8),
        fields={"return_number": rng.integers(1, 4, n).astype(np.uint8)},
        schema="mangrove3d",
    )


def write_plain_ply(path: Path, columns: dict[str, np.ndarray], *, text: bool) -> None:
    table = np.empty(
        len(next(iter(columns.values()))), dtype=[(k, v.dtype) for k, v in columns.items()]
    )
    for key, values in columns.items():
        table[key] = values
    PlyData([PlyElement.describe(table, "vertex")], text=text).write(str(path))


@pytest.mark.parametrize("text", [False, True], ids=["binary", "ascii"])
@pytest.mark.parametrize(
    ("intensity_name", "label_name"),
    [
        ("intensity", "label"),
        ("scalar_intensity", "class"),
        ("reflectance", "classification"),
        ("remission", "scalar_label"),
        ("Intensity", "semantic"),
    ],
)
def test_reads_common_property_names(
    tmp_path: Path, text: bool, intensity_name: str, label_name: str
) -> None:
    rng = np.random.default_rng(0)
    n = 200
    xyz = rng.uniform(-5, 5, (n, 3)).astype(np.float32)
    columns: dict[str, np.ndarray] = {
        "x": xyz[:, 0],
        "y": xyz[:, 1],
        "z": xyz[:, 2],
        intensity_name: rng.uniform(0, 100, n).astype(np.float32),
        label_name: rng.integers(0, 4, n).astype(np.uint8),
        "nx": rng.normal(size=n).astype(np.float32),
    }
    path = tmp_path / "plain.ply"
    write_plain_ply(path, columns, text=text)
    scan = read_scan(path, schema="mangrove3d")
    np.testing.assert_allclose(scan.world_xyz(), xyz, atol=1e-5)
    assert scan.intensity is not None
    np.testing.assert_allclose(scan.intensity, columns[intensity_name], rtol=1e-6)
    np.testing.assert_array_equal(scan.labels, columns[label_name])
    assert scan.schema == "mangrove3d"
    assert set(scan.fields) == {"nx"}


def test_binary_round_trip_keeps_everything(tmp_path: Path) -> None:
    scan = sample_scan()
    pose = np.eye(4)
    pose[:3, 3] = [1.5, -2.0, 0.25]
    scan = scan.with_pose(pose)
    path = write_scan(scan, tmp_path / "out.ply")
    assert PlyData.read(str(path)).text is False
    back = read_scan(path)
    np.testing.assert_allclose(back.world_xyz(), scan.world_xyz(), atol=1e-5)
    np.testing.assert_array_equal(back.pose, pose)
    np.testing.assert_array_equal(back.intensity, scan.intensity)
    np.testing.assert_array_equal(back.rgb, scan.rgb)
    np.testing.assert_array_equal(back.labels, scan.labels)
    np.testing.assert_array_equal(back.fields["return_number"], scan.fields["return_number"])
    assert back.schema == "mangrove3d"


def test_large_offset_written_as_double_keeps_a_millimetre(tmp_path: Path) -> None:
    scan = sample_scan(offset=(712_345.678, 5_401_234.567, 312.5))
    path = write_scan(scan, tmp_path / "geo.ply")
    vertex = PlyData.read(str(path))["vertex"]
    assert vertex["x"].dtype == np.float64  # any PLY reader sees the true coordinates
    back = read_scan(path)
    assert np.abs(back.world_xyz() - scan.world_xyz()).max() < 1e-3
    assert np.abs(back.xyz).max() < 1_000  # stored relative to an offset near the points


def test_small_scan_written_as_float32(tmp_path: Path) -> None:
    path = write_scan(sample_scan(), tmp_path / "local.ply")
    assert PlyData.read(str(path))["vertex"]["x"].dtype == np.float32


def test_class_colours_are_not_read_back_as_scan_colours(tmp_path: Path) -> None:
    scan = sample_scan()
    scan.rgb = None
    path = write_scan(scan, tmp_path / "classes.ply")
    vertex = PlyData.read(str(path))["vertex"]
    palette = np.asarray([vertex["red"], vertex["green"], vertex["blue"]]).T
    from spherelabel.schemas import load_schema

    np.testing.assert_array_equal(palette, load_schema("mangrove3d").palette()[scan.labels])
    assert read_scan(path).rgb is None


def rgb_of(path: Path) -> list[int]:
    rgb = read_scan(path).rgb
    assert rgb is not None
    return list(rgb[0].tolist())


def test_sixteen_bit_and_float_colours(tmp_path: Path) -> None:
    n = 10
    xyz = np.linspace(1, 2, 3 * n, dtype=np.float32).reshape(n, 3)
    path = tmp_path / "wide.ply"
    write_plain_ply(
        path,
        {
            "x": xyz[:, 0],
            "y": xyz[:, 1],
            "z": xyz[:, 2],
            "red": np.full(n, 65535, np.uint16),
            "green": np.full(n, 256, np.uint16),
            "blue": np.zeros(n, np.uint16),
        },
        text=False,
    )
    assert rgb_of(path) == [255, 1, 0]
    write_plain_ply(
        path,
        {
            "x": xyz[:, 0],
            "y": xyz[:, 1],
            "z": xyz[:, 2],
            "r": np.ones(n, np.float32),
            "g": np.full(n, 0.5, np.float32),
            "b": np.zeros(n, np.float32),
        },
        text=True,
    )
    assert rgb_of(path) == [255, 128, 0]


ASCII_WITH_FACES = """ply
format ascii 1.0
comment made by hand
element vertex 4
property double x
property double y
property double z
property uchar label
element face 1
property list uchar int vertex_indices
end_header
1000000.0005 2000000.25 10 1
1000001.5 2000000.5 11 2
1000002.125 2000001 12 3
1000003 2000002 13.0625 0
3 0 1 2
"""


def test_ascii_fast_path_with_a_face_element(tmp_path: Path) -> None:
    path = tmp_path / "mesh.ply"
    path.write_text(ASCII_WITH_FACES)
    scan = read_scan(path)
    assert len(scan) == 4
    np.testing.assert_array_equal(scan.labels, [1, 2, 3, 0])
    assert abs(scan.world_xyz()[0, 0] - 1000000.0005) < 1e-4  # text precision, not float32's
    cut = tmp_path / "cut.ply"
    cut.write_text("\n".join(ASCII_WITH_FACES.splitlines()[:13]) + "\n")
    with pytest.raises(ScanReadError, match="declares 4 vertices"):
        read_scan(cut)


def test_ascii_vertex_with_a_list_property_uses_plyfile(tmp_path: Path) -> None:
    path = tmp_path / "lists.ply"
    path.write_text(
        "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n"
        "property float z\nproperty list uchar float extra\nend_header\n"
        "1 2 3 2 0.5 0.5\n4 5 6 1 0.25\n"
    )
    scan = read_scan(path)
    np.testing.assert_allclose(scan.world_xyz(), [[1, 2, 3], [4, 5, 6]])
    assert scan.fields == {}
