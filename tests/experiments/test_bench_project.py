"""``spherelabel bench project`` small: whole processes timed, the anchor in the same run."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from app.main import main


@pytest.mark.slow
def test_bench_project_small(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    assert main(["synth", "--out", str(tmp_path), "--step", "2", "--format", "ply"]) == 0
    scan = next(tmp_path.glob("*.ply"))
    monkeypatch.chdir(tmp_path)  # docs/benchmarks.md is written relative to the working folder
    out = tmp_path / "project.json"
    args = ["bench", "project", "--input", str(scan), "--repeat", "1", "--json", str(out)]
    assert main(args) == 0
    result = json.loads(out.read_text())
    cases = result["cases"]
    assert set(cases) == {"warm", "warm, --no-previews", "cold (empty numba cache)"}
    assert all(c["wall_s"] > 0 and c["cpu_s"] > 0 for c in cases.values())
    assert result["anchor"]["total_s"] > 0 and result["points"] > 1000
    # compiling every kernel costs seconds that a cached run does not pay
    assert result["cold_vs_warm"] > 1.0
    assert "## project" in (tmp_path / "docs" / "benchmarks.md").read_text()


def test_bench_project_refuses_a_missing_scan(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["bench", "project", "--input", str(tmp_path / "none.laz")]) == 2
    assert capsys.readouterr().err.count("\n") == 1
