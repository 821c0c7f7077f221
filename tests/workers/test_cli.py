"""``spherelabel worker`` and ``spherelabel bench loop``: help, bad input, no torch at parse."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from app.main import main

ROOT = Path(__file__).resolve().parents[2]


def test_worker_and_bench_loop_have_help(capsys: pytest.CaptureFixture[str]) -> None:
    for argv in (["worker", "--help"], ["bench", "loop", "--help"]):
        with pytest.raises(SystemExit) as exit_:
            main(argv)
        assert exit_.value.code == 0
    out = capsys.readouterr().out
    assert "--concurrency" in out and "--device" in out and "--json" in out


def test_bad_worker_settings_exit_2_with_one_line(tmp_path: Path) -> None:
    env = {"SPHERELABEL_DATA_DIR": str(tmp_path), "SPHERELABEL_QUEUE_URL": "amqp://nowhere/"}
    for argv, env_extra in ((["--concurrency", "0"], {}), ([], env)):
        proc = subprocess.run(
            [sys.executable, "-m", "app.main", "worker", *argv],
            env={"PATH": "/usr/bin:/bin", "PYTHONPATH": str(ROOT), **env_extra},
            cwd=tmp_path,
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert proc.returncode == 2, proc.stderr
        assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr


def test_the_parser_builds_without_torch_or_huey() -> None:
    code = (
        "import sys; from app.main import build_parser; build_parser(); "
        "bad = [m for m in ('torch', 'huey', 'sqlalchemy') if m in sys.modules]; "
        "sys.exit(1 if bad else 0)"
    )
    assert subprocess.run([sys.executable, "-c", code], timeout=120).returncode == 0
