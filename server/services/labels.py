"""Label versions: validating masks, saving append-only versions without lost updates, history,
revert, and accepting the ensemble's pseudo-label.

A save names the version it was based on. It advances ``scans.head_version`` with
``UPDATE scans SET head_version = base + 1 WHERE id = :id AND head_version = base``: if someone
saved in between, no row matches and the save is refused with 409 and the current version. The
unique (scan_id, version) constraint backs this up, so it holds across processes and on PostgreSQL.
"""

from __future__ import annotations

import hashlib
import io
import re
import struct
import threading
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import sqlalchemy as sa
from PIL import Image, UnidentifiedImageError
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from spherelabel.scan import UNLABELLED

from ..db import AnnotationEvent, LabelSource, LabelVersion, Scan, ScanStatus
from ..db.session import begin_write, rows_affected
from ..errors import Conflict, Invalid, NotFound, PreconditionRequired, StaleVersion
from ..schemas.labels import AcceptRequest, Region
from ..storage import Storage
from . import artefacts as artefacts_service
from . import predictions as predictions_service
from . import projects as projects_service

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_IF_MATCH = re.compile(r'^\s*(?:W/)?"?v?(\d{1,9})(?:-[0-9a-f]*)?"?\s*$')


def etag(version: int, mask_sha256: str | None) -> str:
    """The ETag of a label version: changes with the version and with its content."""
    return f'"v{version}-{(mask_sha256 or "none")[:12]}"'


def parse_if_match(value: str | None) -> int:
    """The base version named by If-Match (``"v3-…"``, ``v3`` or ``3``; 0 = no labels yet)."""
    if value is None:
        raise PreconditionRequired(
            "send If-Match with the label version the mask was based on (0 for the first save)",
            hint='the ETag of GET …/labels, e.g. If-Match: "v3-0123456789ab"',
        )
    m = _IF_MATCH.match(value)
    if m is None:
        raise Invalid(f"If-Match {value!r} names no label version", code="bad_if_match")
    return int(m.group(1))


def encode_png(image: np.ndarray) -> bytes:
    """A single-channel uint8 image as PNG (fast compression: masks are mostly flat)."""
    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(image, dtype=np.uint8), mode="L").save(
        buf, format="PNG", compress_level=1
    )
    return buf.getvalue()


def _open_png(data: bytes, shape: tuple[int, int], what: str) -> tuple[np.ndarray, list[int]]:
    """(H, W) uint8 values of a single-channel PNG and their 256-bin histogram (Pillow's, in C:
    a third of numpy's bincount on a 540 × 1440 mask)."""
    h, w = shape
    _check_header(data, shape, what)
    try:
        with Image.open(io.BytesIO(data)) as img:
            if img.format != "PNG":
                raise Invalid(
                    f"the {what} must be a PNG, got {img.format}", code="unsupported_format"
                )
            if img.size != (w, h):  # checked before decoding: no decompression bombs
                raise Invalid(
                    f"the {what} is {img.size[0]}×{img.size[1]} pixels, the scan's grid is {w}×{h}",
                    code="wrong_size",
                    expected=[h, w],
                )
            if img.mode not in ("L", "P", "1"):
                raise Invalid(
                    f"the {what} must be 8-bit single-channel (class ids), got mode {img.mode}",
                    code="wrong_mode",
                )
            grey = img.convert("L") if img.mode == "1" else img
            grey.load()
            return np.asarray(grey, dtype=np.uint8), grey.histogram()[:256]
    except Image.DecompressionBombError:  # another format claiming a huge size
        detail = f"the {what} claims more pixels than any scan grid"
        raise Invalid(detail, code="wrong_size") from None
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as exc:
        raise Invalid(f"the {what} is not a readable PNG: {exc}", code="corrupt_file") from None


def _check_header(data: bytes, shape: tuple[int, int], what: str) -> None:
    """422 for a PNG whose header names another size than the scan's grid, read from the IHDR
    bytes before Pillow sees the file (a header claiming 100000 × 100000 is a decompression bomb:
    Pillow would refuse it with an error of its own, or allocate it)."""
    if data[:8] != _PNG_SIGNATURE or len(data) < 24 or data[12:16] != b"IHDR":
        return  # not a PNG: Pillow names the format (or fails to read it) below
    w, h = struct.unpack(">II", data[16:24])
    if (h, w) != shape:
        raise Invalid(
            f"the {what} is {w}×{h} pixels, the scan's grid is {shape[1]}×{shape[0]}",
            code="wrong_size",
            expected=list(shape),
        )


def decode_mask(
    data: bytes, *, shape: tuple[int, int], num_classes: int
) -> tuple[np.ndarray, list[int]]:
    """(H, W) uint8 class ids from a PNG and their 256-bin histogram; unknown ids (not 0..K-1,
    not 255) -> 422."""
    mask, counts = _open_png(data, shape, "mask")
    _check_ids(counts, num_classes)
    return mask, counts


def storable_png(data: bytes) -> bytes | None:
    """``data`` itself if it is already the stored form (8-bit grey PNG), else None (re-encode).

    Call after ``decode_mask`` accepted it; saves re-encoding the common upload.
    """
    with Image.open(io.BytesIO(data)) as img:
        return data if img.mode == "L" and img.format == "PNG" else None


def class_counts(mask: np.ndarray) -> list[int]:
    """The 256-bin histogram of a (H, W) uint8 mask."""
    return Image.fromarray(np.ascontiguousarray(mask, dtype=np.uint8), mode="L").histogram()


def _check_ids(counts: list[int], num_classes: int) -> None:
    bad = [i for i, n in enumerate(counts) if n and i >= num_classes and i != UNLABELLED]
    if bad:
        raise Invalid(
            f"unknown class id(s) {bad[:10]} in the mask: the schema has ids 0..{num_classes - 1}"
            f" (255 = unlabelled)",
            code="unknown_class",
            class_ids=[int(b) for b in bad[:10]],
        )


def decode_verified(data: bytes, *, shape: tuple[int, int]) -> np.ndarray:
    """(H, W) bool from a PNG where any non-zero value means verified."""
    return _open_png(data, shape, "verified mask")[0] > 0


@dataclass
class Edit:
    """Annotation effort attached to a save (becomes an annotation event)."""

    tool: str
    active_seconds: float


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
    save compares against its base version without decoding its PNG again."""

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
        mask = load_mask(storage, row)
        self.put(row.mask_sha256, mask)
        return mask

    def put(self, sha256: str, mask: np.ndarray) -> None:
        mask = mask.copy()
        mask.setflags(write=False)
        with self._lock:
            self._items[sha256] = mask
            self._items.move_to_end(sha256)
            while len(self._items) > self._size:
                self._items.popitem(last=False)


_recent = _RecentMasks(32)  # 32 × 540 × 1440 bytes ≈ 25 MB per process


def load_verified(storage: Storage, row: LabelVersion | None, shape: tuple[int, int]) -> np.ndarray:
    if row is None or row.verified_sha256 is None:
        return np.zeros(shape, dtype=bool)
    with Image.open(storage.path(row.verified_sha256)) as img:
        return np.asarray(img, dtype=np.uint8) > 0


def current_mask_file(session: Session, storage: Storage, scan: Scan) -> tuple[Path, str, int]:
    """(PNG path, ETag, version) of the scan's current mask (an empty one at version 0)."""
    row = head(session, scan)
    if row is not None:
        return storage.path(row.mask_sha256), etag(row.version, row.mask_sha256), row.version
    path, key = _derived_png(
        session, storage, scan, "empty-mask", lambda: empty_mask(storage, session, scan)
    )
    return path, etag(0, key), 0


def current_verified_file(session: Session, storage: Storage, scan: Scan) -> tuple[Path, str]:
    """(PNG path, ETag) of the current verified-pixel mask (1 = verified)."""
    shape = require_ready(scan)
    row = head(session, scan)
    if row is not None and row.verified_sha256 is not None:
        return storage.path(row.verified_sha256), f'"{row.verified_sha256[:32]}"'
    path, key = _derived_png(
        session, storage, scan, "no-verified", lambda: np.zeros(shape, dtype=np.uint8)
    )
    return path, f'"{key}"'


def _derived_png(
    session: Session, storage: Storage, scan: Scan, what: str, make: Callable[[], np.ndarray]
) -> tuple[Path, str]:
    """A PNG computed from the scan's maps, kept in the storage cache (not a blob: no fsync)."""
    shape = require_ready(scan)
    winner = artefacts_service.scan_blobs(session, scan_id=scan.id).get("winner.npy")
    void = projects_service.class_schema(scan.project).void
    source = f"{what}:{winner or shape}:{void}"
    key = hashlib.sha256(source.encode()).hexdigest()[:32]
    path = storage.cache_path(f"{key}.png")
    if not path.is_file():
        path = storage.put_cache(f"{key}.png", encode_png(make()))
    return path, key


def save_version(
    session: Session,
    storage: Storage,
    *,
    scan: Scan,
    base_version: int,
    mask: np.ndarray,
    verified: np.ndarray | None,
    author_id: int | None,
    source: LabelSource,
    message: str = "",
    reverted_from: int | None = None,
    model_version_id: int | None = None,
    edit: Edit | None = None,
    mask_png: bytes | None = None,
    counts: list[int] | None = None,
) -> LabelVersion:
    """Append version ``base_version + 1``; StaleVersion (409) if the head moved meanwhile.

    Args:
        mask: (H, W) uint8 class ids, 255 = unlabelled (already validated).
        verified: (H, W) bool pixels a person checked; None keeps the base version's.
        mask_png: ``mask`` already encoded as an 8-bit grey PNG (``storable_png``), stored as is.
        counts: the 256-bin histogram of ``mask`` if the caller has it (``decode_mask``).
    """
    shape = require_ready(scan)
    check_base(scan, base_version)
    base_row = head(session, scan)
    mask_bytes = mask_png if mask_png is not None else encode_png(mask)
    blobs = artefacts_service.scan_blobs(session, scan_id=scan.id)
    valid = artefacts_service.valid_mask(storage, blobs.get("winner.npy"), shape)
    n_valid = max(int(np.count_nonzero(valid)), 1)
    labelled = int(np.count_nonzero(valid & (mask != UNLABELLED)))
    verified_bytes = None
    if verified is None:  # unchanged: the base version's mask and count
        verified_sha = None if base_row is None else base_row.verified_sha256
        n_verified = 0 if base_row is None else base_row.verified_pixels
    else:
        verified_bytes = encode_png(verified.astype(np.uint8))
        n_verified = int(np.count_nonzero(valid & verified))
    counts = class_counts(mask) if counts is None else counts
    changed = None
    if edit is not None:
        before = _recent.get(storage, base_row) if base_row else empty_mask(storage, session, scan)
        changed = int(np.count_nonzero(before != mask))

    begin_write(session)
    new = base_version + 1
    moved = session.execute(
        sa.update(Scan)
        .where(Scan.id == scan.id, Scan.head_version == base_version)
        .values(
            head_version=new,
            labelled_fraction=labelled / n_valid,
            verified_fraction=n_verified / n_valid,
        )
    )
    if rows_affected(moved) != 1:
        session.rollback()
        current = session.scalar(sa.select(Scan.head_version).where(Scan.id == scan.id))
        if current is None:
            raise NotFound(f"scan {scan.id} does not exist")
        _stale(scan.id, current)
    # Only a save that won the conditional UPDATE stores its files (a lost race writes nothing);
    # inside the transaction, so a failed write leaves no version pointing at a missing blob.
    mask_blob = storage.put_bytes(mask_bytes)
    if verified_bytes is not None:
        verified_sha = storage.put_bytes(verified_bytes).sha256
    row = LabelVersion(
        scan_id=scan.id,
        version=new,
        parent_version=base_version or None,
        author_id=author_id,
        source=source,
        mask_sha256=mask_blob.sha256,
        verified_sha256=verified_sha,
        class_counts={str(i): n for i, n in enumerate(counts) if n},
        labelled_pixels=labelled,
        verified_pixels=n_verified,
        reverted_from=reverted_from,
        model_version_id=model_version_id,
        message=message,
    )
    session.add(row)
    if edit is not None and changed is not None:
        session.add(
            AnnotationEvent(
                user_id=author_id,
                scan_id=scan.id,
                label_version=new,
                tool=edit.tool,
                pixels_changed=changed,
                active_seconds=edit.active_seconds,
            )
        )
    try:
        session.commit()
    except IntegrityError:
        session.rollback()
        current = session.scalar(sa.select(Scan.head_version).where(Scan.id == scan.id))
        _stale(scan.id, current or 0)
    scan.head_version = new
    _recent.put(mask_blob.sha256, mask)
    return row


def check_base(scan: Scan, base_version: int) -> None:
    """StaleVersion (409) now if ``base_version`` is not the scan's head: callers check before
    reading or decoding anything. The conditional UPDATE of ``save_version`` still decides."""
    if base_version != scan.head_version:
        _stale(scan.id, scan.head_version)


def _stale(scan_id: int, current: int) -> None:
    raise StaleVersion(
        f"scan {scan_id} is at label version {current}: someone saved since your base version;"
        " reload, merge and save again",
        current_version=current,
    )


def revert(
    session: Session,
    storage: Storage,
    *,
    scan: Scan,
    base_version: int,
    to_version: int,
    author_id: int,
    message: str,
) -> LabelVersion:
    """A new version with the content (mask and verified pixels) of ``to_version``."""
    check_base(scan, base_version)
    old = get_version(session, scan_id=scan.id, version=to_version)
    shape = require_ready(scan)
    return save_version(
        session,
        storage,
        scan=scan,
        base_version=base_version,
        mask=load_mask(storage, old),
        verified=load_verified(storage, old, shape),
        author_id=author_id,
        source=LabelSource.manual,
        message=message or f"revert to version {to_version}",
        reverted_from=to_version,
    )


def region_mask(region: Region, shape: tuple[int, int]) -> np.ndarray:
    """(H, W) bool of a half-open box; columns past W wrap around (periodic azimuth)."""
    h, w = shape
    if region.row0 >= h:
        raise Invalid(
            f"region starts at row {region.row0}, the grid has {h} rows", code="bad_region"
        )
    out = np.zeros(shape, dtype=bool)
    cols = np.arange(region.col0, min(region.col1, region.col0 + w)) % w
    out[region.row0 : min(region.row1, h), cols] = True
    return out


def accept_pseudo(
    session: Session,
    storage: Storage,
    *,
    scan: Scan,
    base_version: int,
    request: AcceptRequest,
    author_id: int,
) -> LabelVersion:
    """Copy the pseudo-label into the mask where ``request`` selects; those pixels are verified."""
    shape = require_ready(scan)
    check_base(scan, base_version)
    pred = predictions_service.find_prediction(
        session, scan=scan, model_version_id=request.model_version_id
    )
    pseudo = np.asarray(
        predictions_service.prediction_map(session, storage, prediction=pred, name="pseudo_label")
    )
    blobs = artefacts_service.scan_blobs(session, scan_id=scan.id)
    select = artefacts_service.valid_mask(storage, blobs.get("winner.npy"), shape).copy()
    if request.region is not None:
        select &= region_mask(request.region, shape)
    if request.min_confidence is not None:
        confidence = predictions_service.prediction_map(
            session, storage, prediction=pred, name="confidence"
        )
        select &= np.asarray(confidence) >= request.min_confidence
    base_row = head(session, scan)
    mask = load_mask(storage, base_row) if base_row else empty_mask(storage, session, scan)
    if request.only_unlabelled:
        select &= mask == UNLABELLED
    mask = mask.copy()
    mask[select] = pseudo[select]
    verified = load_verified(storage, base_row, shape) | select
    return save_version(
        session,
        storage,
        scan=scan,
        base_version=base_version,
        mask=mask,
        verified=verified,
        author_id=author_id,
        source=LabelSource.pseudo,
        message=request.message
        or f"accepted {int(select.sum())} pixels of model version {pred.model_version_id}",
        model_version_id=pred.model_version_id,
    )
