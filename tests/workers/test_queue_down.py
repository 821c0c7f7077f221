"""A worker started while its queue (Redis) does not answer: one line per try, doubling waits,
no traceback; it keeps trying until stopped (SIGTERM: exit 0). The start also swept what killed
jobs left in the data dir's tmp folder."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _dead_port() -> int:
    with socket.socket() as s:  # bound, then closed: nothing listens there
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_a_worker_against_a_dead_redis_retries_in_one_line_each(tmp_path: Path) -> None:
    data = tmp_path / "data"
    left = data / "tmp" / "work-killed-train"
    left.mkdir(parents=True)
    (left / "member-0.ckpt").write_bytes(b"c" * 1000)
    then = time.time() - 7 * 3600
    for p in (left / "member-0.ckpt", left):
        os.utime(p, (then, then))
    port = _dead_port()
    env = {
        **os.environ,
        "PYTHONPATH": str(ROOT),
        "SPHERELABEL_DATA_DIR": str(data),
        "SPHERELABEL_QUEUE_URL": f"redis://127.0.0.1:{port}/0",
        "SPHERELABEL_WORKER_QUEUE_RETRY_MAX_S": "2",
    }
    env.pop("SPHERELABEL_DATABASE_URL", None)
    proc = subprocess.Popen(
        [sys.executable, "-m", "app.main", "worker"],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    assert proc.stdout is not None
    lines: list[str] = []
    deadline = time.monotonic() + 120
    while sum("does not answer" in line for line in lines) < 3:
        assert time.monotonic() < deadline, lines
        line = proc.stdout.readline()
        assert line, f"the worker exited early: {lines}"
        lines.append(line.rstrip("\n"))
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=30)
    lines += out.splitlines()
    assert proc.returncode == 0, lines
    assert not any("Traceback" in line for line in lines), "\n".join(lines)
    tries = [line for line in lines if "does not answer" in line]
    assert f"127.0.0.1:{port}" in tries[0] and "Connection refused" in tries[0]
    assert [t.rsplit("retrying in ", 1)[1] for t in tries[:3]] == ["1 s", "2 s", "2 s"]
    assert "stopped before the queue answered" in lines[-1]
    assert not left.exists()  # the start's temp sweep removed the killed training's folder
