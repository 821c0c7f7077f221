"""HTTP caching helpers shared by the routes that serve stored files (ETag, If-None-Match).

Every file these routes serve is immutable under its path: a blob is named by its SHA-256 and a
cache file by the ETag of its content. So the bytes of small ones are kept in memory per process
(bounded LRU) and sent as one body: no stat, open and read in the thread pool per request.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from pathlib import Path
from urllib.parse import quote

from fastapi import Response
from fastapi.responses import FileResponse

MEMORY_FILE_BYTES = 4 * 1024 * 1024
"""Files up to this size are served from memory; larger ones are streamed from disk."""


class _BytesLRU:
    """Immutable file contents by path, least recently used evicted first (thread-safe)."""

    def __init__(self, budget: int) -> None:
        self._budget = budget
        self._used = 0
        self._items: OrderedDict[str, bytes] = OrderedDict()
        self._lock = threading.Lock()

    def set_budget(self, budget: int) -> None:
        with self._lock:
            self._budget = budget
            self._evict()

    def _evict(self) -> None:
        while self._used > self._budget and self._items:
            self._used -= len(self._items.popitem(last=False)[1])

    def get(self, path: Path) -> bytes | None:
        if self._budget <= 0:
            return None
        key = str(path)
        with self._lock:
            data = self._items.get(key)
            if data is not None:
                self._items.move_to_end(key)
                return data
        try:
            if path.stat().st_size > MEMORY_FILE_BYTES:
                return None
            data = path.read_bytes()
        except OSError:
            return None  # gone (a cleared cache file): the caller streams it or re-renders
        with self._lock:
            if key not in self._items:
                self._items[key] = data
                self._used += len(data)
                self._evict()
        return data


_memory = _BytesLRU(256 * 2**20)


def set_memory_budget(budget_bytes: int) -> None:
    """The most bytes of file copies this process keeps (``Settings.file_cache_mb``; 0 = none)."""
    _memory.set_budget(budget_bytes)


def not_modified(if_none_match: str | None, etag: str) -> bool:
    """Whether an If-None-Match header lists ``etag`` (or ``*``)."""
    if not if_none_match:
        return False
    tags = {t.strip().removeprefix("W/") for t in if_none_match.split(",")}
    return "*" in tags or etag in tags


class StoredFileResponse(FileResponse):
    """A FileResponse read in 4 MiB chunks: a large file goes out in few thread-pool reads."""

    chunk_size = 4 * 1024 * 1024


def file_response(
    path: Path,
    media_type: str,
    etag: str,
    *,
    immutable: bool = False,
    filename: str | None = None,
    extra: dict[str, str] | None = None,
) -> Response:
    """A stored file with its ETag; immutable content may be cached, the rest is revalidated.

    Call it from a sync route (it may read the file)."""
    cache = "private, max-age=31536000, immutable" if immutable else "private, no-cache"
    headers = {"ETag": etag, "Cache-Control": cache, **(extra or {})}
    data = _memory.get(path)
    if data is None:
        return StoredFileResponse(path, media_type=media_type, headers=headers, filename=filename)
    if filename is not None:
        headers["Content-Disposition"] = _attachment(filename)
    return Response(content=data, media_type=media_type, headers=headers)


def _attachment(filename: str) -> str:
    """What FileResponse sends for ``filename`` (RFC 5987 for non-ASCII names)."""
    quoted = quote(filename)
    if quoted != filename:
        return f"attachment; filename*=utf-8''{quoted}"
    return f'attachment; filename="{filename}"'
