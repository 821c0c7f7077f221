"""The bounded header check (``spherelabel.io.probe``): what headers declare, faults found without
reading the points, memory independent of the file's size."""

from __future__ import annotations

import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from spherelabel.errors import ScanReadError
from spherelabel.io import probe, read_scans, write_scan
from spherelabel.scan import Scan


def cloud(n: int, seed: int = 0) -> Scan:
    rng = np.random.default_rng(seed)
    return Scan(
        xyz=rng.normal(0, 5, (n, 3)).astype(np.float32),
        intensity=rng.random(n, dtype=np.float32),
        offset=np.array([512_000.0, 6_543_000.0, 100.0]),
    )


HEADER = "{cols}\n{rows}\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n"


def ptx(scans: int, rows: int = 5, cols: int = 4, cut: int = 0) -> bytes:
    """``scans`` PTX scans of rows x cols points; ``cut`` characters off the end."""
    rng = np.random.default_rng(1)
    out = []
    for _ in range(scans):
        out.append(HEADER.format(cols=cols, rows=rows))
        points = rng.uniform(-5, 5, (rows * cols, 3))
        out += [f"{x:.3f} {y:.3f} {z:.3f} 0.5\n" for x, y, z in points]
    text = "".join(out)
    return text[: len(text) - cut].encode() if cut else text.encode()


def test_headers_declare_points_scans_and_bounds(tmp_path: Path) -> None:
    scan = cloud(1000)
    fmt, (head,) = probe(write_scan(scan, tmp_path / "a.las"))
    assert fmt == "las" and head.points == 1000 and head.bounds is not None
    world = scan.world_xyz()
    assert np.allclose(head.bounds[0], world.min(axis=0), atol=2e-3)
    assert np.allclose(head.bounds[1], world.max(axis=0), atol=2e-3)
    assert probe(write_scan(scan, tmp_path / "a.ply"))[1][0].points == 1000
    assert probe(write_scan(scan, tmp_path / "a.npz"))[1][0].points == 1000
    (tmp_path / "two.ptx").write_bytes(ptx(2))
    fmt, heads = probe(tmp_path / "two.ptx")
    assert fmt == "ptx" and [(h.name, h.points, h.has_pose) for h in heads] == [
        ("two/scan0", 20, True),
        ("two/scan1", 20, True),
    ]
    assert [s.name for s in read_scans(tmp_path / "two.ptx")] == [h.name for h in heads]


@pytest.mark.parametrize("name", ["cut.ply", "cut.las", "cut.laz", "cut.ptx"])
def test_truncated_files_are_found_from_their_headers(tmp_path: Path, name: str) -> None:
    path = tmp_path / name
    if name.endswith(".ptx"):
        path.write_bytes(ptx(2, cut=30))
    else:
        data = write_scan(cloud(2000), tmp_path / f"whole{path.suffix}").read_bytes()
        path.write_bytes(data[: len(data) * 2 // 3])
    with pytest.raises(ScanReadError, match="truncated") as found:
        probe(path)
    with pytest.raises(ScanReadError) as read:  # the full read says the same first
        read_scans(path)
    assert str(read.value) == str(found.value)


def test_the_check_does_not_read_the_points(tmp_path: Path) -> None:
    path = write_scan(cloud(3_000_000), tmp_path / "big.ply")  # 48 MB
    tracemalloc.start()
    fmt, (head,) = probe(path)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert head.points == 3_000_000 and peak < 4 * 2**20, peak
