"""Bad input: a typed one-line error naming the file, never a traceback or a half-written file."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from app.main import main
from spherelabel.errors import (
    FileTooLargeError,
    LabelError,
    ScanReadError,
    SphereLabelError,
    UnknownFormatError,
)
from spherelabel.io import read_scan, write_scan
from spherelabel.scan import Scan


def small_scan(n: int = 2000) -> Scan:
    rng = np.random.default_rng(8)
    return Scan(
        xyz=rng.uniform(-10, 10, (n, 3)),
        intensity=rng.uniform(0, 1, n).astype(np.float32),
        labels=rng.integers(0, 3, n).astype(np.uint8),
    )


def truncated(path: Path, keep: float) -> Path:
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])
    return path


def corpus(folder: Path) -> dict[str, tuple[Path, type[SphereLabelError]]]:
    """name -> (file, the error it must raise)."""
    cases: dict[str, tuple[Path, type[SphereLabelError]]] = {}

    def add(name: str, filename: str, content: bytes, error: type[SphereLabelError]) -> None:
        path = folder / filename
        path.write_bytes(content)
        cases[name] = (path, error)

    add("empty ply", "empty.ply", b"", ScanReadError)
    add("empty laz", "empty.laz", b"", ScanReadError)
    add(
        "garbage .las",
        "garbage.las",
        bytes(np.random.default_rng(0).integers(0, 256, 4096, dtype=np.uint8)),
        ScanReadError,
    )
    add("garbage .e57", "garbage.e57", b"not an e57 file at all" * 10, ScanReadError)
    add("garbage .npz", "garbage.npz", b"PK\x03\x04 but no zip", ScanReadError)
    add(
        "wrong ply header",
        "header.ply",
        b"ply\nformat binary_little_endian 1.0\nelement vertex x\nend_header\n",
        ScanReadError,
    )
    add("no ply magic", "magic.ply", b"hello\nend_header\n", ScanReadError)
    add("unknown suffix", "scan.dat", b"\x00\x01\x02 nothing known", UnknownFormatError)
    add("nan everywhere", "nan.xyz", b"nan nan nan\ninf 1 2\n", ScanReadError)
    add("all at the origin", "zeros.xyz", b"0 0 0\n0 0 0\n", ScanReadError)
    add("letters in rows", "letters.xyz", b"1 2 3\n1 2 x\n", ScanReadError)
    add("header only", "header.csv", b"x,y,z\n\n", ScanReadError)
    add("bad kitti size", "frame.bin", b"\x00" * 17, ScanReadError)

    ply = write_scan(small_scan(), folder / "cut.ply")
    cases["truncated binary ply"] = (truncated(ply, 0.6), ScanReadError)
    laz = write_scan(small_scan(), folder / "cut.laz")
    cases["truncated laz"] = (truncated(laz, 0.5), ScanReadError)
    las = write_scan(small_scan(), folder / "cut.las")
    cases["truncated las"] = (truncated(las, 0.7), ScanReadError)
    npz = write_scan(small_scan(), folder / "cut.npz")
    cases["truncated npz"] = (truncated(npz, 0.5), ScanReadError)
    (folder / "labels.npz").write_bytes(b"")
    np.savez(folder / "labels.npz", xyz=np.ones((4, 3)), labels=np.array([1, 2, 300, 4]))
    cases["label id over 255"] = (folder / "labels.npz", LabelError)
    return cases


def test_corpus_raises_typed_errors(tmp_path: Path) -> None:
    for name, (path, error) in corpus(tmp_path).items():
        with pytest.raises(error) as info:
            read_scan(path)
        message = str(info.value)
        assert str(path) in message, name
        assert "\n" not in message and "Traceback" not in message, name


def test_label_ids_outside_the_schema(tmp_path: Path) -> None:
    path = tmp_path / "l.npz"
    np.savez(path, xyz=np.ones((4, 3)), labels=np.array([1, 2, 30, 4]))
    read_scan(path)  # no schema: any 0..255 id
    with pytest.raises(LabelError, match=r"\[30\] are not in schema 'mangrove3d'"):
        read_scan(path, schema="mangrove3d")
    with pytest.raises(LabelError):
        write_scan(
            Scan(xyz=np.ones((4, 3)), labels=np.array([1, 2, 30, 4], np.uint8)),
            tmp_path / "o.ply",
            schema="mangrove3d",
        )


def test_non_finite_rows_are_dropped_and_counted(tmp_path: Path) -> None:
    path = tmp_path / "holes.xyz"
    path.write_text("1 2 3\nnan 1 1\n4 5 6\n1 inf 2\n7 8 9\n")
    scan = read_scan(path)
    assert len(scan) == 3
    assert scan.report.dropped_non_finite == 2 and scan.report.points_in_file == 5


def test_max_bytes(tmp_path: Path) -> None:
    path = write_scan(small_scan(), tmp_path / "big.ply")
    with pytest.raises(FileTooLargeError, match="over the limit"):
        read_scan(path, max_bytes=1000)
    assert len(read_scan(path, max_bytes=10**9)) == 2000


def test_failed_write_leaves_no_file(tmp_path: Path) -> None:
    scan = small_scan()
    scan.fields["bad"] = np.array(["text"] * len(scan))  # PLY has no string type
    target = tmp_path / "half.ply"
    with pytest.raises(SphereLabelError):
        write_scan(scan, target)
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(SphereLabelError, match="folder does not exist"):
        write_scan(small_scan(), tmp_path / "missing" / "x.ply")
    with pytest.raises(UnknownFormatError, match="cannot write e57"):
        write_scan(small_scan(), tmp_path / "x.e57")


def test_failed_overwrite_keeps_the_old_file(tmp_path: Path) -> None:
    target = write_scan(small_scan(), tmp_path / "keep.las")
    before = target.read_bytes()
    scan = small_scan()
    scan.fields["bad"] = np.array(["text"] * len(scan))
    with pytest.raises(SphereLabelError):
        write_scan(scan, target)
    assert target.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["keep.las"]


def test_cli_prints_one_line_and_exits_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    for name, (path, _) in corpus(tmp_path).items():
        assert main(["info", str(path)]) == 2, name
        out, err = capsys.readouterr()
        assert out == "" and err.count("\n") == 1, (name, err)
        assert err.startswith("spherelabel info: error: "), (name, err)


def test_console_script_exit_code(tmp_path: Path) -> None:
    path = tmp_path / "garbage.laz"
    path.write_bytes(b"garbage" * 100)
    done = subprocess.run(
        [sys.executable, "-m", "app.main", "info", str(path)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1 and "LASF" in done.stderr
