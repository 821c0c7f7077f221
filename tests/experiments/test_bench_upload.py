"""``spherelabel bench upload`` small: real uvicorn, real curl, the table appended."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from app.main import main


@pytest.mark.slow
def test_bench_upload_small(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)  # docs/benchmarks.md is written relative to the working folder
    out = tmp_path / "upload.json"
    code = main(["bench", "upload", "--scans", "2", "--step", "2", "--reps", "1",
                 "--json", str(out)])  # fmt: skip
    assert code == 0
    result = json.loads(out.read_text())
    assert result["first_statuses"] == ["uploaded"] * 2
    assert result["second_statuses"] == ["skipped"] * 2
    assert result["curl_mb_s"] > 0 and result["client_mb_s"] > 0 and result["ratio"] > 0
    assert "## upload" in (tmp_path / "docs" / "benchmarks.md").read_text()


def test_bench_upload_refuses_nonsense(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "upload", "--scans", "0"]) == 2
    assert capsys.readouterr().err.count("\n") == 1
