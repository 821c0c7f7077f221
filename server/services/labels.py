"""Label versions: validating masks, saving append-only versions without lost updates, history,
revert, and accepting the ensemble's pseudo-label.

A save names the version it was based on. It advances ``scans.head_version`` with
``UPDATE scans SET head_version = base + 1 WHERE id = :id AND head_version = base``: if someone
saved in between, no row matches and the save is refused with 409 and the current version. The
unique (scan_id, version) constraint backs this up, so it holds across processes and on PostgreSQL.
"""

from __future__ import annotations

import hashlib
import threading
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import sqlalchemy as sa
from PIL import Image
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from spherelabel.scan import UNLABELLED

from ..db import AnnotationEvent, LabelSource, LabelVersion, Scan, ScanStatus
from ..db.session import begin_write, rows_affected
from ..errors import Conflict, Invalid, NotFound, StaleVersion
from ..schemas.labels import AcceptRequest, Region
from ..storage import BlobWriter, Storage
from . import artefacts as artefacts_service
from . import label_merge
from . import predictions as predictions_service
from . import projects as projects_service
from .label_files import class_counts, encode_png, etag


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


_MERGE_ATTEMPTS = 20  # each failed attempt means another save committed: the scan moves on


def _mask_of(
    storage: Storage, session: Session, scan: Scan, row: LabelVersion | None
) -> np.ndarray:
    """(H, W) uint8 content of a version (read-only), the empty mask for None (version 0)."""
    return _recent.get(storage, row) if row is not None else empty_mask(storage, session, scan)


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
    merge: bool = False,
) -> LabelVersion:
    """Append a version after the head; ``mask`` was edited from ``base_version``.

    On the head's own version the mask is stored as it is. If others saved since: with
    ``merge`` the pixels it changed against its base are laid onto the head (MergeConflict, 409,
    where both sides changed a pixel differently; the new row's parent is the head it was merged
    onto), without it StaleVersion (409). Each attempt ends in a conditional UPDATE of the head
    in the transaction that inserts the row, so no update is ever lost.

    Args:
        mask: (H, W) uint8 class ids, 255 = unlabelled (already validated).
        verified: (H, W) bool pixels a person checked; None keeps the base version's (merged:
            the head's).
        mask_png: ``mask`` already encoded as an 8-bit grey PNG (``storable_png``), stored as is.
        counts: the 256-bin histogram of ``mask`` if the caller has it (``decode_mask``).
    """
    shape = require_ready(scan)
    if not merge or base_version > scan.head_version:
        check_base(scan, base_version)
    base_row = get_version(session, scan_id=scan.id, version=base_version) if base_version else None
    blobs = artefacts_service.scan_blobs(session, scan_id=scan.id)
    valid = artefacts_service.valid_mask(storage, blobs.get("winner.npy"), shape)
    head_version = scan.head_version
    for _ in range(_MERGE_ATTEMPTS):
        head_row = base_row
        out, out_verified, changed = mask, verified, None
        if head_version == base_version:
            if edit is not None:
                changed = int(np.count_nonzero(_mask_of(storage, session, scan, base_row) != mask))
        else:
            head_row = get_version(session, scan_id=scan.id, version=head_version)
            out, changed = label_merge.three_way(
                _mask_of(storage, session, scan, base_row),
                mask,
                _recent.get(storage, head_row),
                scan_id=scan.id,
                base_version=base_version,
                head_version=head_version,
            )
            if verified is not None:
                out_verified = label_merge.merge_verified(
                    load_verified(storage, base_row, shape),
                    verified,
                    load_verified(storage, head_row, shape),
                )
            mask_png = counts = None
        row = _append(
            session,
            storage,
            scan=scan,
            head_row=head_row,
            head_version=head_version,
            mask=out,
            verified=out_verified,
            valid=valid,
            fields={
                "author_id": author_id,
                "source": source,
                "reverted_from": reverted_from,
                "model_version_id": model_version_id,
                "message": message,
            },
            edit=edit if changed is not None else None,
            changed=changed or 0,
            mask_png=mask_png,
            counts=counts,
        )
        if row is not None:
            return row
        current = session.scalar(sa.select(Scan.head_version).where(Scan.id == scan.id))
        if current is None:
            raise NotFound(f"scan {scan.id} does not exist")
        if not merge:
            _stale(scan.id, current)
        head_version = current
    _stale(scan.id, head_version)
    raise AssertionError  # unreachable: _stale raises


def _append(
    session: Session,
    storage: Storage,
    *,
    scan: Scan,
    head_row: LabelVersion | None,
    head_version: int,
    mask: np.ndarray,
    verified: np.ndarray | None,
    valid: np.ndarray,
    fields: dict[str, object],
    edit: Edit | None,
    changed: int,
    mask_png: bytes | None,
    counts: list[int] | None,
) -> LabelVersion | None:
    """Insert version ``head_version + 1`` if the head is still ``head_version``, else None.

    ``mask``, ``verified``: the final (H, W) content; ``valid``: (H, W) bool pixels with a point.
    """
    n_valid = max(int(np.count_nonzero(valid)), 1)
    labelled = int(np.count_nonzero(valid & (mask != UNLABELLED)))
    mask_bytes = mask_png if mask_png is not None else encode_png(mask)
    verified_bytes, verified_sha = None, None
    if verified is None:  # unchanged: the head's mask and count
        verified_sha = None if head_row is None else head_row.verified_sha256
        n_verified = 0 if head_row is None else head_row.verified_pixels
    else:
        verified_bytes = encode_png(verified.astype(np.uint8))
        n_verified = int(np.count_nonzero(valid & verified))
    counts = class_counts(mask) if counts is None else counts
    # The files are written and fsynced before the transaction and renamed into place only by a
    # save that won the conditional UPDATE (a lost race stores nothing): the head's row lock, or
    # SQLite's write lock, is held for the rename, not the disk flush.
    writers = [storage.writer() for _ in range(1 if verified_bytes is None else 2)]
    try:
        for w, data in zip(writers, [mask_bytes, verified_bytes], strict=False):
            w.write(data or b"")
            w.sync()
        row = _insert(
            session,
            scan=scan,
            head_version=head_version,
            writers=writers,
            verified_sha=verified_sha,
            fractions=(labelled / n_valid, n_verified / n_valid),
            values={
                "class_counts": {str(i): n for i, n in enumerate(counts) if n},
                "labelled_pixels": labelled,
                "verified_pixels": n_verified,
                **fields,
            },
            edit=edit,
            changed=changed,
        )
    finally:
        for w in writers:
            w.discard()
    if row is not None:
        _recent.put(row.mask_sha256, mask)
    return row


def _insert(
    session: Session,
    *,
    scan: Scan,
    head_version: int,
    writers: list[BlobWriter],
    verified_sha: str | None,
    fractions: tuple[float, float],
    values: dict[str, object],
    edit: Edit | None,
    changed: int,
) -> LabelVersion | None:
    """The write transaction of ``_append``: advance the head if it is still ``head_version``,
    commit the blob writers (mask, then verified if given), insert the row; None if it moved."""
    begin_write(session)
    new = head_version + 1
    moved = session.execute(
        sa.update(Scan)
        .where(Scan.id == scan.id, Scan.head_version == head_version)
        .values(head_version=new, labelled_fraction=fractions[0], verified_fraction=fractions[1])
    )
    if rows_affected(moved) != 1:
        session.rollback()
        return None
    # inside the transaction, so a failed rename leaves no version pointing at a missing blob
    mask_sha = writers[0].commit().sha256
    if len(writers) > 1:
        verified_sha = writers[1].commit().sha256
    row = LabelVersion(
        scan_id=scan.id,
        version=new,
        parent_version=head_version or None,
        mask_sha256=mask_sha,
        verified_sha256=verified_sha,
        **values,
    )
    session.add(row)
    if edit is not None:
        session.add(
            AnnotationEvent(
                user_id=values["author_id"],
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
        return None
    scan.head_version = new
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


def patched(
    session: Session,
    storage: Storage,
    *,
    scan: Scan,
    base_version: int,
    patch: np.ndarray,
    row0: int,
    col0: int,
    verified_patch: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray | None]:
    """The whole mask (and verified mask) a compact save means: its base version's with the patch
    written at (row0, col0) (columns wrap around); ``save_version(merge=True)`` takes it from there.

    Args:
        patch: (h, w) uint8 class ids of the changed region (already validated).
        verified_patch: (h, w) bool of the same region, or None (verified pixels unchanged).
    """
    shape = require_ready(scan)
    if base_version > scan.head_version:
        check_base(scan, base_version)
    if verified_patch is not None and verified_patch.shape != patch.shape:
        raise Invalid(
            f"the verified patch is {verified_patch.shape[1]}×{verified_patch.shape[0]} pixels,"
            f" the mask patch {patch.shape[1]}×{patch.shape[0]}: they cover one region",
            code="wrong_size",
        )
    base_row = get_version(session, scan_id=scan.id, version=base_version) if base_version else None
    mask = label_merge.apply_patch(_mask_of(storage, session, scan, base_row), patch, row0, col0)
    if verified_patch is None:
        return mask, None
    verified = load_verified(storage, base_row, shape)
    return mask, label_merge.apply_patch(verified, verified_patch, row0, col0)
