"""``spherelabel info``: text and JSON, multi-scan files, the default grid, bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from app.main import main
from spherelabel.io import write_scan
from spherelabel.scan import Scan

from .test_io_ptx import ptx_block, rotation_z


def labelled_scan(n: int = 1000) -> Scan:
    rng = np.random.default_rng(9)
    return Scan(
        xyz=rng.uniform(-10, 10, (n, 3)),
        intensity=rng.uniform(0, 1, n).astype(np.float32),
        labels=rng.integers(0, 3, n).astype(np.uint8),
        schema="mangrove3d",
    )


def test_text_output(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = write_scan(labelled_scan(), tmp_path / "s.ply")
    assert main(["info", str(path), "--zenith", "paper"]) == 0
    out = capsys.readouterr().out
    assert "format ply" in out and "1,000" in out
    assert "540 × 1440" in out
    assert "schema mangrove3d" in out
    for key in ("fields", "bbox", "range", "zenith", "pose"):
        assert key in out


def test_json_output(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = write_scan(labelled_scan(), tmp_path / "s.laz")
    assert main(["info", str(path), "--json", "--zenith", "paper"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["format"] == "las"
    (scan,) = info["scans"]
    assert scan["points"] == 1000
    assert scan["grid"]["shape"] == [540, 1440]
    assert scan["range_m"]["max"] <= np.sqrt(3) * 10 + 1e-3
    assert 0 <= scan["zenith_deg"]["min"] <= scan["zenith_deg"]["max"] <= 180
    assert sum(scan["labels"]["classes"].values()) == 1000
    assert set(scan["fields"]) >= {"xyz", "intensity", "labels"}


def test_lists_each_scan(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "site.ptx"
    pose = rotation_z(90, (5.0, 6.0, 7.0))
    path.write_text(
        ptx_block(np.ones((4, 3)), np.eye(4), 2, 2) + ptx_block(np.ones((6, 3)), pose, 3, 2)
    )
    assert main(["info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "scan site/scan0 (1 of 2)" in out and "scan site/scan1 (2 of 2)" in out
    assert "scanner at (5.000, 6.000, 7.000)" in out


def test_format_and_schema_options(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "points.dat"
    path.write_text("1 2 3 0\n2 3 4 1\n")
    assert main(["info", str(path)]) == 2
    assert "--format" in capsys.readouterr().err
    assert main(["info", str(path), "--format", "xyz"]) == 0
    assert "2 (in file 2" in capsys.readouterr().out
    assert main(["info", str(path), "--format", "xyz", "--schema", "no-such-schema"]) == 2
    assert "no class schema" in capsys.readouterr().err


def test_real_riegl_info(capsys: pytest.CaptureFixture[str]) -> None:
    from tests.conftest import shared_file

    path = shared_file("tls/rtls_riegl_vz400i_single_scan.laz")
    assert main(["info", str(path), "--json"]) == 0
    (scan,) = json.loads(capsys.readouterr().out)["scans"]
    assert scan["points"] == 1_046_843
    assert 28 < scan["zenith_deg"]["min"] < 30 and 130 < scan["zenith_deg"]["max"] < 132  # README
    assert scan["range_m"]["min"] > 1 and scan["range_m"]["max"] < 16
