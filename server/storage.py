"""Content-addressed file storage under the data dir.

Blobs live at ``blobs/ab/cdef…`` named by their SHA-256, so nothing a row references is ever
overwritten: a new content is a new name, the same content is stored once. Every write goes to a
temporary file in the same file system, is fsynced and renamed into place (then the directory is
fsynced), so a crash leaves the whole blob or nothing. Uploaded scans are stored byte-identical.
``cache/`` holds derived renderings (PNG layers) keyed by their ETag; it may be deleted at any time.

Blobs no row refers to any more (a deleted scan's files) are removed only by ``remove_unreferenced``
(``spherelabel storage gc``), under an exclusive lock that every blob write takes shared: a write
that finds its blob already stored refreshes the file's mtime, so the collector sees it as young.

``tmp/`` holds what is being written: ``blob-*`` files of uploads and stores, ``work-*`` folders of
ingests and trainings (checkpoints), exports on their way out. A killed process leaves them
behind; ``sweep_temp`` (``storage gc`` and every worker start) deletes those untouched for a given
age. A live writer holds a Unix lock on its temp file (``blob-*``) or on the ``.live`` file inside
its folder (``work-*``), released by the kernel when the process dies, so a sweep never takes one
that is still in use, however long a training runs.
"""

from __future__ import annotations

import fcntl
import hashlib
import io
import os
import re
import shutil
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

import numpy as np

BLOB_NAME = re.compile(r"^[0-9a-f]{64}$")
"""A blob's name: its SHA-256 as lowercase hex."""
_CACHE_KEY = re.compile(r"^[0-9A-Za-z_.-]{1,128}$")
_CHUNK = 1 << 20


@dataclass(frozen=True)
class BlobRef:
    sha256: str
    size: int


@dataclass(frozen=True)
class Swept:
    """What ``sweep_temp`` removed (or, in a dry run, would remove) and what it left alone."""

    deleted: int
    deleted_bytes: int
    live: int
    young: int


@dataclass(frozen=True)
class Collected:
    """What ``remove_unreferenced`` found and did (``deleted`` also counts a dry run's picks)."""

    blobs: int
    blob_bytes: int
    deleted: int
    deleted_bytes: int
    young: int


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


class BlobWriter:
    """A streamed write: ``write`` chunks (hashed as they come), then ``commit`` or ``discard``."""

    def __init__(self, storage: Storage, limit: int | None) -> None:
        self._storage = storage
        self._limit = limit
        self._hash = hashlib.sha256()
        fd, name = tempfile.mkstemp(dir=storage.tmp_dir, prefix="blob-")
        fcntl.flock(fd, fcntl.LOCK_EX)  # live: ``sweep_temp`` leaves it alone until closed
        self.temp_path = Path(name)
        self._fh: BinaryIO = os.fdopen(fd, "wb")
        self.size = 0
        self._synced = False

    def write(self, chunk: bytes) -> None:
        """Append ``chunk``; raises OverflowError once the total passes the limit."""
        self.size += len(chunk)
        if self._limit is not None and self.size > self._limit:
            raise OverflowError(f"more than {self._limit} bytes")
        self._hash.update(chunk)
        self._fh.write(chunk)
        self._synced = False

    def flush(self) -> None:
        """Hand the written bytes to the file, so ``temp_path`` can be read before ``commit``."""
        self._fh.flush()

    def sync(self) -> None:
        """Flush and fsync the written bytes now, so that ``commit`` (under a caller's lock) is
        only the rename."""
        self._fh.flush()
        os.fsync(self._fh.fileno())
        self._synced = True

    def commit(self) -> BlobRef:
        self._fh.flush()
        if not self._synced:
            os.fsync(self._fh.fileno())
        self._fh.close()
        return self._storage._adopt(self.temp_path, self._hash.hexdigest(), self.size)

    def discard(self) -> None:
        if not self._fh.closed:
            self._fh.close()
        self.temp_path.unlink(missing_ok=True)


class Storage:
    """Blobs and caches under ``root`` (the data dir)."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root).resolve()
        self.blob_dir = self.root / "blobs"
        self.tmp_dir = self.root / "tmp"
        self.cache_dir = self.root / "cache"
        for d in (self.blob_dir, self.tmp_dir, self.cache_dir):
            d.mkdir(parents=True, exist_ok=True)

    # -- paths -------------------------------------------------------------------------------
    def path(self, sha256: str) -> Path:
        """Where blob ``sha256`` lives; the name is checked, so no caller can leave the data dir."""
        if not BLOB_NAME.match(sha256):
            raise ValueError(f"not a sha256 hex digest: {sha256!r}")
        return self.blob_dir / sha256[:2] / sha256[2:]

    def exists(self, sha256: str) -> bool:
        return self.path(sha256).is_file()

    def _adopt(self, temp: Path, sha256: str, size: int) -> BlobRef:
        """Rename a complete, fsynced temp file into place; if the blob exists, keep the old one."""
        target = self.path(sha256)
        with self._blob_lock(exclusive=False):
            if target.exists():
                temp.unlink()
                os.utime(target)  # referenced again: young for a collector that runs now
                return BlobRef(sha256, size)
            target.parent.mkdir(exist_ok=True)
            os.chmod(temp, 0o444)
            try:
                os.link(temp, target)  # fails instead of replacing if another writer won the race
            except FileExistsError:
                pass
            finally:
                temp.unlink()
        _fsync_dir(target.parent)
        return BlobRef(sha256, size)

    @contextmanager
    def _blob_lock(self, *, exclusive: bool) -> Iterator[None]:
        """Writers share it; the collector holds it alone (a Unix file lock: every process)."""
        with open(self.root / "blobs.lock", "ab") as fh:
            fcntl.flock(fh, fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH)
            yield

    # -- collection --------------------------------------------------------------------------
    def remove_unreferenced(
        self, referenced: set[str], *, min_age_s: float, dry_run: bool = False
    ) -> Collected:
        """Delete every blob not in ``referenced`` whose file is older than ``min_age_s``.

        ``referenced`` must be read from the database before this is called: a blob stored since
        then is young (written or re-referenced after the read), which ``min_age_s`` must cover."""
        blobs = blob_bytes = deleted = deleted_bytes = young = 0
        cutoff = time.time() - min_age_s
        with self._blob_lock(exclusive=True):
            for path in sorted(self.blob_dir.glob("??/*")):
                sha = path.parent.name + path.name
                if not BLOB_NAME.match(sha) or not path.is_file():
                    continue
                stat = path.stat()
                size = stat.st_size
                blobs, blob_bytes = blobs + 1, blob_bytes + size
                if sha in referenced:
                    continue
                if stat.st_mtime > cutoff:
                    young += 1
                    continue
                deleted, deleted_bytes = deleted + 1, deleted_bytes + size
                if not dry_run:
                    path.unlink()
        return Collected(blobs, blob_bytes, deleted, deleted_bytes, young)

    # -- writes ------------------------------------------------------------------------------
    def writer(self, *, limit: int | None = None) -> BlobWriter:
        return BlobWriter(self, limit)

    @contextmanager
    def writing(self, *, limit: int | None = None) -> Iterator[BlobWriter]:
        """``with storage.writing() as w: w.write(...)``; commit explicitly, discarded otherwise."""
        w = self.writer(limit=limit)
        try:
            yield w
        finally:
            w.discard()

    def put_bytes(self, data: bytes) -> BlobRef:
        w = self.writer()
        try:
            w.write(data)
            return w.commit()
        finally:
            w.discard()

    def put_stream(self, src: BinaryIO, *, limit: int | None = None) -> BlobRef:
        w = self.writer(limit=limit)
        try:
            while chunk := src.read(_CHUNK):
                w.write(chunk)
            return w.commit()
        finally:
            w.discard()

    def put_file(self, path: Path) -> BlobRef:
        with open(path, "rb") as fh:
            return self.put_stream(fh)

    def put_array(self, array: np.ndarray) -> BlobRef:
        """Store ``array`` as a ``.npy`` blob (loadable with ``np.load(mmap_mode='r')``)."""
        buf = io.BytesIO()
        np.save(buf, np.ascontiguousarray(array), allow_pickle=False)
        return self.put_bytes(buf.getvalue())

    # -- reads -------------------------------------------------------------------------------
    def read_bytes(self, sha256: str) -> bytes:
        return self.path(sha256).read_bytes()

    def load_array(self, sha256: str, *, mmap: bool = True) -> np.ndarray:
        return np.load(self.path(sha256), mmap_mode="r" if mmap else None, allow_pickle=False)

    # -- derived cache -----------------------------------------------------------------------
    def cache_path(self, key: str, folder: str | None = None) -> Path:
        """The cache file ``key``, in the cache's subfolder ``folder`` if given (a group that is
        listed on its own, e.g. one scan's presence heartbeats)."""
        for part in (key,) if folder is None else (folder, key):
            if not _CACHE_KEY.match(part) or part.startswith("."):
                raise ValueError(f"bad cache key {part!r}")
        return self.cache_dir / key if folder is None else self.cache_dir / folder / key

    def put_cache(self, key: str, data: bytes, folder: str | None = None) -> Path:
        """Write a derived file atomically (no fsync: a lost cache entry is only re-rendered)."""
        target = self.cache_path(key, folder)
        if folder is not None:
            target.parent.mkdir(exist_ok=True)
        fd, name = tempfile.mkstemp(dir=self.tmp_dir, prefix="cache-")
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.replace(name, target)
        return target

    @contextmanager
    def temp_dir(self) -> Iterator[str]:
        """A scratch folder inside the data dir (same file system as the blobs), removed on exit;
        locked while in use (its ``.live`` file) so ``sweep_temp`` never takes it."""
        path = Path(tempfile.mkdtemp(dir=self.tmp_dir, prefix="work-"))
        try:
            with open(path / LIVE_FILE, "wb") as lock:
                fcntl.flock(lock, fcntl.LOCK_EX)
                yield str(path)
        finally:
            shutil.rmtree(path, ignore_errors=True)

    # -- temp sweep --------------------------------------------------------------------------
    def sweep_temp(self, *, min_age_s: float, dry_run: bool = False) -> Swept:
        """Delete what killed processes left in ``tmp/``: entries untouched for ``min_age_s``
        (a folder counts its newest file) that no live process holds locked."""
        deleted = deleted_bytes = live = young = 0
        cutoff = time.time() - min_age_s
        for entry in sorted(self.tmp_dir.iterdir()):
            try:
                lock_target = entry / LIVE_FILE if entry.is_dir() else entry
                if _held(lock_target):
                    live += 1
                    continue
                newest, size = _newest_and_size(entry)
                if newest > cutoff:
                    young += 1
                    continue
                if not dry_run:
                    if entry.is_dir():
                        shutil.rmtree(entry)
                    else:
                        entry.unlink()
            except FileNotFoundError:  # its owner finished and removed it meanwhile
                continue
            deleted, deleted_bytes = deleted + 1, deleted_bytes + size
        return Swept(deleted, deleted_bytes, live, young)


LIVE_FILE = ".live"


def _held(path: Path) -> bool:
    """Whether another open file description holds a lock on ``path`` (False if it is absent)."""
    try:
        with open(path, "rb") as fh:
            try:
                fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                return True
            fcntl.flock(fh, fcntl.LOCK_UN)
            return False
    except FileNotFoundError:
        return False


def _newest_and_size(entry: Path) -> tuple[float, int]:
    """(newest mtime, total bytes) of a file, or of a folder and everything inside it."""
    stat = entry.stat()
    if not entry.is_dir():
        return stat.st_mtime, stat.st_size
    newest, size = stat.st_mtime, 0
    for root, _dirs, files in os.walk(entry):
        for name in files:
            try:
                st = os.stat(os.path.join(root, name))
            except FileNotFoundError:
                continue
            newest, size = max(newest, st.st_mtime), size + st.st_size
    return newest, size
