"""``spherelabel bench api`` small: real uvicorn, real client processes, the chain check."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from experiments.bench.api_bench import run_api_benchmark
from experiments.bench.api_load import run_clients
from spherelabel.errors import ConfigError


def test_bench_api_small_sqlite(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)  # docs/benchmarks.md is written relative to the working folder
    out = tmp_path / "api.json"
    rc = run_api_benchmark(
        seconds=3,
        users=3,
        scans=1,
        think_ms=100,
        databases=["sqlite"],
        pg_url="",
        json_path=str(out),
    )
    assert rc == 0
    (run,) = json.loads(out.read_text())["runs"]
    assert run["errors"] == 0 and run["lost_updates"] == 0 and run["chain_breaks"] == 0
    assert run["saves"] > 0 and run["saves_verified"] == run["saves"]
    assert {"layer_png", "label_save", "label_get", "review_queue"} <= set(run["routes"])
    assert run["anchor_static_png"]["n"] > 0
    assert "## api" in (tmp_path / "docs" / "benchmarks.md").read_text()


def test_bench_api_unknown_database() -> None:
    with pytest.raises(ConfigError, match="unknown database"):
        run_api_benchmark(
            seconds=1, users=1, scans=1, think_ms=0, databases=["mysql"], pg_url="", json_path=None
        )


def test_client_that_cannot_connect_is_reported_not_hung() -> None:
    """A client failing in its warm-up breaks the start barrier; every client reports back."""
    jobs = [
        {"base": "http://127.0.0.1:9", "files": ["a.png"], "seconds": 1, "think_s": 0, "seed": i}
        for i in range(2)
    ]
    logs, _ = run_clients("static", jobs)
    assert len(logs) == 2
    assert all(log.errors for log in logs)
    assert any("ConnectError" in e for log in logs for e in log.errors)
