"""HTTP caching helpers shared by the routes that serve stored files (ETag, If-None-Match)."""

from __future__ import annotations

from pathlib import Path

from fastapi.responses import FileResponse


def not_modified(if_none_match: str | None, etag: str) -> bool:
    """Whether an If-None-Match header lists ``etag`` (or ``*``)."""
    if not if_none_match:
        return False
    tags = {t.strip().removeprefix("W/") for t in if_none_match.split(",")}
    return "*" in tags or etag in tags


class StoredFileResponse(FileResponse):
    """A FileResponse read in 4 MiB chunks: a layer PNG goes out in one thread-pool read, not 25."""

    chunk_size = 4 * 1024 * 1024


def file_response(
    path: Path,
    media_type: str,
    etag: str,
    *,
    immutable: bool = False,
    filename: str | None = None,
    extra: dict[str, str] | None = None,
) -> StoredFileResponse:
    """A stored file with its ETag; immutable content may be cached, the rest is revalidated."""
    cache = "private, max-age=31536000, immutable" if immutable else "private, no-cache"
    headers = {"ETag": etag, "Cache-Control": cache, **(extra or {})}
    return StoredFileResponse(path, media_type=media_type, headers=headers, filename=filename)
