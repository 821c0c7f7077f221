"""Reading label versions: one version, the head, the history (who saved each, the tool and
pixels of its edit), a version's mask and verified pixels (recent masks kept decoded), and the
empty mask of a scan before its first save."""

from __future__ import annotations

import logging
import struct
import threading
import zlib
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
import sqlalchemy as sa
from PIL import Image
from sqlalchemy.orm import Session

from spherelabel.scan import UNLABELLED

from ..db import AnnotationEvent, LabelVersion, Scan, ScanStatus, User
from ..errors import Conflict, NotFound
from ..storage import Storage
from . import artefacts as artefacts_service
from . import projects as projects_service

log = logging.getLogger(__name__)


def get_version(session: Session, *, scan_id: int, version: int) -> LabelVersion:
    row = session.scalar(
        sa.select(LabelVersion).where(
            LabelVersion.scan_id == scan_id, LabelVersion.version == version
        )
    )
    if row is None:
        raise NotFound(f"scan {scan_id} has no label version {version}")
    return row


def head(session: Session, scan: Scan) -> LabelVersion | None:
    if scan.head_version == 0:
        return None
    return get_version(session, scan_id=scan.id, version=scan.head_version)


def history(session: Session, *, scan_id: int, limit: int, offset: int) -> list[LabelVersion]:
    q = (
        sa.select(LabelVersion)
        .where(LabelVersion.scan_id == scan_id)
        .order_by(LabelVersion.version.desc())
        .limit(limit)
        .offset(offset)
    )
    return list(session.scalars(q))


@dataclass(frozen=True)
class Provenance:
    """Who saved a version and the edit it recorded (an annotation event), if any."""

    author: str | None
    tool: str | None
    pixels_changed: int | None


def provenance(session: Session, *, scan_id: int, versions: list[int]) -> dict[int, Provenance]:
    """For each of ``versions`` of a scan: the author's name and the tool / pixels of its edit."""
    if not versions:
        return {}
    authors = {
        v: name
        for v, name in session.execute(
            sa.select(LabelVersion.version, User.name)
            .join(User, User.id == LabelVersion.author_id)
            .where(LabelVersion.scan_id == scan_id, LabelVersion.version.in_(versions))
        )
    }
    edits = {
        v: (tool, n)
        for v, tool, n in session.execute(
            sa.select(
                AnnotationEvent.label_version, AnnotationEvent.tool, AnnotationEvent.pixels_changed
            ).where(AnnotationEvent.scan_id == scan_id, AnnotationEvent.label_version.in_(versions))
        )
        if v is not None
    }
    return {v: Provenance(authors.get(v), *(edits.get(v) or (None, None))) for v in versions}


def require_ready(scan: Scan) -> tuple[int, int]:
    if scan.status is not ScanStatus.ready or scan.height is None or scan.width is None:
        raise Conflict(
            f"scan {scan.id} is {scan.status.value}: labels need its maps (wait for the ingest)",
            code="scan_not_ready",
        )
    return scan.height, scan.width


def empty_mask(storage: Storage, session: Session, scan: Scan) -> np.ndarray:
    """The mask before any version: 255 (unlabelled) where a point is, Void where none."""
    shape = require_ready(scan)
    blobs = artefacts_service.scan_blobs(session, scan_id=scan.id)
    valid = artefacts_service.valid_mask(storage, blobs.get("winner.npy"), shape)
    void = projects_service.class_schema(scan.project).void
    return np.where(valid, UNLABELLED, UNLABELLED if void is None else void).astype(np.uint8)


def load_mask(storage: Storage, row: LabelVersion) -> np.ndarray:
    with Image.open(storage.path(row.mask_sha256)) as img:
        return np.asarray(img, dtype=np.uint8)


class _RecentMasks:
    """Decoded masks of recent versions by blob SHA-256 (read-only; blobs never change), so a
    save compares against its base version without decoding its PNG again.

    Across processes (uvicorn workers) the newest save of each scan is also left undecoded in
    the storage cache (``share``): the next save there, often in the other process, merges onto
    that head and reads it back in a tenth of a PNG decode."""

    def __init__(self, size: int) -> None:
        self._size = size
        self._items: OrderedDict[str, np.ndarray] = OrderedDict()
        self._lock = threading.Lock()

    def get(self, storage: Storage, row: LabelVersion) -> np.ndarray:
        with self._lock:
            mask = self._items.get(row.mask_sha256)
            if mask is not None:
                self._items.move_to_end(row.mask_sha256)
                return mask
        mask = _shared(storage, row)
        if mask is None:
            mask = load_mask(storage, row)
        self.put(row.mask_sha256, mask)
        return mask

    def share(self, storage: Storage, row: LabelVersion, mask: np.ndarray) -> None:
        """Keep ``mask`` (the (H, W) uint8 content of ``row``, just saved) and leave it as its
        scan's shared head: its blob's SHA-256, a CRC-32 of the bytes, the shape, the bytes."""
        self.put(row.mask_sha256, mask)
        data = np.ascontiguousarray(mask, dtype=np.uint8).tobytes()
        head = row.mask_sha256.encode() + struct.pack(">III", zlib.crc32(data), *mask.shape)
        try:
            storage.put_cache(_shared_key(row.scan_id), head + data)
        except OSError:  # the save is committed; without the file others decode the PNG
            log.warning("could not share the head mask of scan %s", row.scan_id, exc_info=True)

    def put(self, sha256: str, mask: np.ndarray) -> None:
        mask = mask.copy()
        mask.setflags(write=False)
        with self._lock:
            self._items[sha256] = mask
            self._items.move_to_end(sha256)
            while len(self._items) > self._size:
                self._items.popitem(last=False)


def _shared_key(scan_id: int) -> str:
    return f"head-mask-{scan_id}.raw"


def _shared(storage: Storage, row: LabelVersion) -> np.ndarray | None:
    """``row``'s mask from its scan's shared head if that is still this version and intact (a
    cache file is written without fsync), else None."""
    try:
        blob = storage.cache_path(_shared_key(row.scan_id)).read_bytes()
    except OSError:
        return None
    sha, rest = blob[:64], blob[64:]
    if sha != row.mask_sha256.encode() or len(rest) < 12:
        return None
    crc, h, w = struct.unpack(">III", rest[:12])
    data = rest[12:]
    if len(data) != h * w or zlib.crc32(data) != crc:
        return None
    return np.frombuffer(data, dtype=np.uint8).reshape(h, w)


recent_masks = _RecentMasks(32)  # 32 × 540 × 1440 bytes ≈ 25 MB per process


def load_verified(storage: Storage, row: LabelVersion | None, shape: tuple[int, int]) -> np.ndarray:
    if row is None or row.verified_sha256 is None:
        return np.zeros(shape, dtype=bool)
    with Image.open(storage.path(row.verified_sha256)) as img:
        return np.asarray(img, dtype=np.uint8) > 0


def mask_of(storage: Storage, session: Session, scan: Scan, row: LabelVersion | None) -> np.ndarray:
    """(H, W) uint8 content of a version (read-only), the empty mask for None (version 0)."""
    return recent_masks.get(storage, row) if row is not None else empty_mask(storage, session, scan)
