"""Content-addressed storage: atomic writes, no overwrite, names that cannot leave the data dir."""

from __future__ import annotations

import hashlib
import io
from pathlib import Path

import numpy as np
import pytest

from server.storage import Storage


def test_blobs_are_named_by_content_and_stored_once(tmp_path: Path) -> None:
    storage = Storage(tmp_path)
    data = b"some scan bytes" * 1000
    a = storage.put_bytes(data)
    b = storage.put_stream(io.BytesIO(data))
    assert a == b and a.sha256 == hashlib.sha256(data).hexdigest() and a.size == len(data)
    path = storage.path(a.sha256)
    assert path.read_bytes() == data
    assert path.is_relative_to(tmp_path / "blobs")
    assert not path.stat().st_mode & 0o222  # read-only: nobody rewrites a referenced blob
    assert list(storage.tmp_dir.iterdir()) == []  # no temp file left behind


def test_an_existing_blob_is_never_replaced(tmp_path: Path) -> None:
    storage = Storage(tmp_path)
    ref = storage.put_bytes(b"abc")
    before = storage.path(ref.sha256).stat()
    storage.put_bytes(b"abc")
    after = storage.path(ref.sha256).stat()
    assert before.st_ino == after.st_ino  # the same file, not a new one renamed over it
    assert storage.read_bytes(ref.sha256) == b"abc"  # (its mtime is refreshed: see gc)


def test_a_failed_streamed_write_leaves_nothing(tmp_path: Path) -> None:
    storage = Storage(tmp_path)
    with pytest.raises(OverflowError):
        storage.put_stream(io.BytesIO(b"x" * 5000), limit=1000)
    assert list(storage.tmp_dir.iterdir()) == []
    assert [p for p in storage.blob_dir.rglob("*") if p.is_file()] == []


def test_arrays_round_trip_as_npy(tmp_path: Path) -> None:
    storage = Storage(tmp_path)
    arr = np.arange(12, dtype=np.float32).reshape(3, 4)
    ref = storage.put_array(arr)
    back = storage.load_array(ref.sha256)
    assert np.array_equal(back, arr) and back.dtype == np.float32


@pytest.mark.parametrize(
    "name", ["../../etc/passwd", "g" * 64, "/abs", "ABCDEF" + "0" * 58, "a" * 63]
)
def test_paths_only_from_hex_digests(tmp_path: Path, name: str) -> None:
    with pytest.raises(ValueError):
        Storage(tmp_path).path(name)


@pytest.mark.parametrize("key", ["../x.png", ".hidden", "a/b.png", ""])
def test_cache_keys_cannot_escape(tmp_path: Path, key: str) -> None:
    with pytest.raises(ValueError):
        Storage(tmp_path).cache_path(key)
