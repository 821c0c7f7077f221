"""What the data volume must do for workers in other containers or on other machines, checked
across processes: a blob one process stores another finds whole and memory-maps; a live worker's
temp folder is locked against another process's sweep until its owner is killed.

The folder is a scratch folder on the local disk, or the one SHARED_VOLUME_TEST_DIR names: point it
at an NFS mount to vet an export before the workers use it (docs/deploy.md, several workers)."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from server.storage import Storage

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture
def shared(tmp_path: Path) -> Iterator[Path]:
    base = Path(os.environ.get("SHARED_VOLUME_TEST_DIR") or tmp_path)
    folder = base / f"shared-volume-test-{uuid.uuid4().hex[:8]}"
    folder.mkdir(parents=True)
    yield folder
    shutil.rmtree(folder, ignore_errors=True)


def _python(code: str, *args: str) -> subprocess.Popen[str]:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.Popen(
        [sys.executable, "-c", code, *args],
        env=env,
        stdout=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )


STORE = """
import sys
import numpy as np
from pathlib import Path
from server.storage import Storage
cube = np.arange(3 * 40 * 90, dtype=np.float32).reshape(3, 40, 90)
print(Storage(Path(sys.argv[1])).put_array(cube).sha256)
"""

HOLD = """
import sys, time
from pathlib import Path
from server.storage import Storage
with Storage(Path(sys.argv[1])).temp_dir() as work:
    (Path(work) / "checkpoint.pt").write_bytes(b"x" * 1000)
    print(work, flush=True)
    time.sleep(600)
"""


def test_a_blob_stored_by_one_process_is_mapped_whole_by_another(shared: Path) -> None:
    proc = _python(STORE, str(shared))
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 0
    sha = out.strip()
    storage = Storage(shared)
    assert storage.exists(sha)
    cube = storage.load_array(sha)  # memory-mapped: the file system must support mmap
    assert isinstance(cube, np.memmap) and cube.shape == (3, 40, 90)
    assert float(cube[2, 39, 89]) == 3 * 40 * 90 - 1
    assert not list(storage.tmp_dir.iterdir())  # renamed into place, nothing left behind


def test_a_live_temp_folder_is_locked_against_another_process_until_its_owner_dies(
    shared: Path,
) -> None:
    proc = _python(HOLD, str(shared))
    try:
        assert proc.stdout is not None
        work = Path(proc.stdout.readline().strip())
        assert work.is_dir()
        storage = Storage(shared)
        swept = storage.sweep_temp(min_age_s=0)
        assert (swept.live, swept.deleted) == (1, 0) and work.is_dir()
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # as a lost machine or an OOM kill: no clean-up
        proc.wait(timeout=30)
    assert work.is_dir()  # left behind; its lock went with the process
    deadline = time.monotonic() + 30  # NFS releases a dead client's locks a little later
    while (swept := storage.sweep_temp(min_age_s=0)).deleted == 0:
        assert time.monotonic() < deadline, f"still locked: {swept}"
        time.sleep(0.5)
    assert not work.exists()
