"""``spherelabel bench io`` on tiny inputs: JSON, the markdown section, ratios."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from app.main import main
from spherelabel.io import write_scan
from spherelabel.scan import Scan


def test_bench_io_small(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)  # docs/benchmarks.md is written relative to the working folder
    rng = np.random.default_rng(0)
    laz = write_scan(
        Scan(xyz=rng.uniform(-5, 5, (5000, 3)), fields={"return_number": np.ones(5000, np.uint8)}),
        tmp_path / "small.laz",
    )
    out = tmp_path / "io.json"
    assert (
        main(
            [
                "bench",
                "io",
                "--json",
                str(out),
                "--laz",
                str(laz),
                "--ply-points",
                "3000",
                "--repeat",
                "3",
            ]
        )
        == 0
    )
    result = json.loads(out.read_text())
    assert result["benchmark"] == "io"
    cases = {c["case"]: c for c in result["cases"]}
    assert {"read LAZ (laspy)", "read PLY binary (plyfile)"} <= set(cases)
    for case in cases.values():
        assert len(case["runs_ours_s"]) == 3 and case["ratio"] > 0
    assert "## io" in (tmp_path / "docs" / "benchmarks.md").read_text()


def test_bench_io_missing_scan(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(["bench", "io", "--laz", str(tmp_path / "none.laz")]) == 2
