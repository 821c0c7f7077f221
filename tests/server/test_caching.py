"""The per-process memory copies of stored files behind ``file_response``."""

from __future__ import annotations

from pathlib import Path

import pytest

from server.routes.caching import _BytesLRU, file_response
from server.settings import Settings


def _file(folder: Path, name: str, size: int) -> Path:
    path = folder / name
    path.write_bytes(bytes([len(name)]) * size)
    return path


def test_least_recently_used_copy_goes_first(tmp_path: Path) -> None:
    lru = _BytesLRU(budget=10)
    a, b, c = (_file(tmp_path, n, 4) for n in ("a", "bb", "ccc"))
    assert lru.get(a) == a.read_bytes()
    assert lru.get(b) == b.read_bytes()
    lru.get(a)  # a is now the most recent
    assert lru.get(c) is not None  # 12 bytes > 10: b goes
    a.unlink()
    b.unlink()
    assert lru.get(a) == bytes([1]) * 4  # still in memory
    assert lru.get(b) is None  # evicted and gone from disk


def test_zero_budget_keeps_nothing_and_shrinking_evicts(tmp_path: Path) -> None:
    lru = _BytesLRU(budget=100)
    a = _file(tmp_path, "a", 8)
    assert lru.get(a) is not None
    lru.set_budget(0)
    assert lru.get(a) is None  # off: the caller streams from disk
    lru.set_budget(100)
    a.unlink()
    assert lru.get(a) is None  # the shrink dropped the copy


def test_file_response_streams_when_no_copy_is_kept(tmp_path: Path) -> None:
    from fastapi.responses import FileResponse

    from server.routes import caching

    path = _file(tmp_path, "x.png", 16)
    caching.set_memory_budget(0)
    try:
        assert isinstance(file_response(path, "image/png", '"x"'), FileResponse)
    finally:
        caching.set_memory_budget(Settings(_env_file=None).file_cache_mb * 2**20)  # type: ignore[call-arg]
    assert file_response(path, "image/png", '"x"').body == path.read_bytes()  # type: ignore[attr-defined]


def test_file_cache_setting_from_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("SPHERELABEL_FILE_CACHE_MB", "0")
    assert Settings(_env_file=None).file_cache_mb == 0  # type: ignore[call-arg]
    monkeypatch.setenv("SPHERELABEL_FILE_CACHE_MB", "-1")
    with pytest.raises(ValueError):
        Settings(_env_file=None)  # type: ignore[call-arg]
