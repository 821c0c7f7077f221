"""``spherelabel bench ingest`` small: real uvicorn, a real worker process, the table appended."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from app.main import main


@pytest.mark.slow
def test_bench_ingest_small(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)  # docs/benchmarks.md is written relative to the working folder
    out = tmp_path / "ingest.json"
    code = main(["bench", "ingest", "--scans", "2", "--step", "2", "--concurrency", "2",
                 "--json", str(out)])  # fmt: skip
    assert code == 0
    result = json.loads(out.read_text())
    (run,) = result["runs"]
    assert run["concurrency"] == 2 and run["jobs"] == 2 and len(run["job_s"]) == 2
    assert all(s > 0 for s in run["job_s"]) and run["wall_s"] >= run["job_median_s"] > 0
    assert run["cores_in_use"] > 0 and result["anchor"]["total_s"] > 0
    assert "## ingest" in (tmp_path / "docs" / "benchmarks.md").read_text()


@pytest.mark.parametrize(
    "argv", [["--scans", "0"], ["--concurrency", "two"], ["--concurrency", "0"], ["--step", "9"]]
)
def test_bench_ingest_refuses_nonsense(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "ingest", *argv]) == 2
    assert capsys.readouterr().err.count("\n") == 1
