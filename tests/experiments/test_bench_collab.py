"""``spherelabel bench collab`` small: real uvicorn, client processes painting disjoint blocks of
one scan, every acknowledged save replayed; the block layout; bad arguments."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from experiments.bench.collab_bench import blocks, run_collab_benchmark
from spherelabel.errors import ConfigError


def test_blocks_tile_the_grid_without_overlap() -> None:
    for users in (1, 4, 20, 33):
        got = blocks(users)
        assert len(got) == users
        cover = [[0] * 1440 for _ in range(540)]
        for r0, c0, r1, c1 in got:
            assert 0 <= r0 < r1 <= 540 and 0 <= c0 < c1 <= 1440 and r1 - r0 > 20 and c1 - c0 > 40
            for r in range(r0, r1, 7):
                for c in range(c0, c1, 7):
                    cover[r][c] += 1
        assert max(max(row) for row in cover) == 1


@pytest.mark.slow
def test_bench_collab_small_sqlite(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)  # docs/benchmarks.md is written relative to the working folder
    out = tmp_path / "collab.json"
    rc = run_collab_benchmark(
        seconds=3,
        users=3,
        think_ms=100,
        refresh_every=2,
        databases=["sqlite"],
        pg_url="",
        json_path=str(out),
    )
    (run,) = json.loads(out.read_text())["runs"]
    assert run["errors"] == 0 and run["lost_updates"] == 0 and run["chain_breaks"] == 0
    assert run["label_save"]["n"] > 0 and run["versions_replayed"] == run["label_save"]["ok"]
    assert run["accepted_first_try"] == 1.0 and rc == 0
    assert run["anchor_save"]["n"] > 0 and run["label_get"]["n"] > 0
    assert "## api-collab" in (tmp_path / "docs" / "benchmarks.md").read_text()


def test_bench_collab_bad_arguments() -> None:
    with pytest.raises(ConfigError, match="unknown database"):
        run_collab_benchmark(
            seconds=1, users=1, think_ms=0, refresh_every=1, databases=["mysql"], pg_url="",
            json_path=None,
        )  # fmt: skip
    with pytest.raises(ConfigError, match="annotators"):
        run_collab_benchmark(
            seconds=1, users=0, think_ms=0, refresh_every=1, databases=["sqlite"], pg_url="",
            json_path=None,
        )  # fmt: skip
