"""Temp files of killed processes (``tmp/blob-*`` of an upload, ``tmp/work-*`` of a training) are
swept by age (``storage gc``, worker start); a live process's are never taken, however old."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from server.db.migrate import upgrade
from server.db.session import Database
from server.settings import Settings
from server.storage import Storage

from .test_blob_gc import _gc

HOLDER = """
import sys, time
from pathlib import Path
from server.storage import Storage
storage = Storage(Path(sys.argv[1]))
writer = storage.writer()
writer.write(b"x" * 4096)  # an upload in flight
with storage.temp_dir() as work:
    (Path(work) / "member-0.ckpt").write_bytes(b"w" * 8192)  # a training's checkpoint
    print("ready", flush=True)
    time.sleep(600)
"""


def _age_all(folder: Path, seconds: float) -> None:
    then = time.time() - seconds
    for root, dirs, files in os.walk(folder):
        for name in dirs + files:
            os.utime(os.path.join(root, name), (then, then))


def _holder(data: Path) -> subprocess.Popen[str]:
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
    proc = subprocess.Popen(
        [sys.executable, "-c", HOLDER, str(data)], stdout=subprocess.PIPE, text=True, env=env
    )
    assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
    return proc


def test_live_temp_files_are_kept_and_a_killed_processs_are_swept(tmp_path: Path) -> None:
    storage = Storage(tmp_path)
    proc = _holder(tmp_path)
    try:
        entries = sorted(p.name.split("-")[0] for p in storage.tmp_dir.iterdir())
        assert entries == ["blob", "work"]
        _age_all(storage.tmp_dir, 3 * 86_400)  # old, but their process is alive
        swept = storage.sweep_temp(min_age_s=3600)
        assert (swept.deleted, swept.live) == (0, 2)
        assert len(list(storage.tmp_dir.iterdir())) == 2
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    young = storage.writer()  # a live writer of this process: kept too
    _age_all(storage.tmp_dir, 0)  # touched just now: young, though their process is gone
    swept = storage.sweep_temp(min_age_s=3600)
    assert (swept.deleted, swept.young, swept.live) == (0, 2, 1)
    _age_all(storage.tmp_dir, 2 * 3600)
    assert storage.sweep_temp(min_age_s=3600, dry_run=True).deleted == 2
    swept = storage.sweep_temp(min_age_s=3600)
    assert swept.deleted == 2 and swept.deleted_bytes >= 8192 and swept.live == 1
    assert [p for p in storage.tmp_dir.iterdir()] == [young.temp_path]
    young.discard()
    assert not list(storage.tmp_dir.iterdir())


def test_storage_gc_sweeps_temp_by_age(tmp_path: Path) -> None:
    data = tmp_path / "data"
    db = Database.from_settings(Settings(_env_file=None, data_dir=data))  # type: ignore[call-arg]
    upgrade(db.engine)
    db.dispose()
    storage = Storage(data)
    storage.put_bytes(b"a blob")  # so the blob walk has something (it is not referenced)
    left = storage.tmp_dir / "work-killed"
    left.mkdir()
    (left / "member-1.ckpt").write_bytes(b"c" * 1000)
    (storage.tmp_dir / "blob-killed").write_bytes(b"b" * 500)
    _age_all(storage.tmp_dir, 10 * 3600)
    r = _gc(data, "--allow-empty", "--min-age-h", "1000", "--temp-min-age-h", "12")
    assert r.returncode == 0 and "temp: deleted 0 left-over" in r.stdout, r.stderr
    r = _gc(data, "--allow-empty", "--min-age-h", "1000")  # the default: 6 h
    assert r.returncode == 0 and "temp: deleted 2 left-over" in r.stdout, r.stderr
    assert not list(storage.tmp_dir.iterdir())
    r = _gc(data, "--temp-min-age-h", "-1")
    assert r.returncode == 2 and "--temp-min-age-h" in r.stderr
