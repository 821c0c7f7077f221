"""Saving label versions: append-only, never a lost update, merged onto a newer head.

A save names the version it was based on. It advances ``scans.head_version`` with
``UPDATE scans SET head_version = head + 1 WHERE id = :id AND head_version = head`` in the
transaction that inserts the version, so if someone saved in between no row matches; the unique
(scan_id, version) constraint backs this up, across processes and on PostgreSQL. When the head is
past the base, the save's changes are merged onto it (``label_merge``); a strict save is refused
with 409 and the current version instead.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np
import sqlalchemy as sa
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from spherelabel.scan import UNLABELLED

from ..db import AnnotationEvent, LabelSource, LabelVersion, Scan
from ..db.session import begin_write, rows_affected
from ..errors import NotFound, StaleVersion
from ..storage import BlobWriter, Storage
from . import artefacts as artefacts_service
from . import label_merge
from .label_files import class_counts, encode_png
from .label_history import get_version, load_verified, mask_of, recent_masks, require_ready


@dataclass
class Edit:
    """Annotation effort attached to a save (becomes an annotation event)."""

    tool: str
    active_seconds: float


_MERGE_ATTEMPTS = 3  # from the second on, the head's lock is held: those win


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
    base: tuple[LabelVersion | None, np.ndarray] | None = None,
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
        base: the row of ``base_version`` (None for version 0) and its (H, W) uint8 mask if the
            caller read them already (``patched``).
    """
    shape = require_ready(scan)
    if not merge or base_version > scan.head_version:
        check_base(scan, base_version)
    if base is None:
        row = get_version(session, scan_id=scan.id, version=base_version) if base_version else None
        base = row, mask_of(storage, session, scan, row)
    base_row, base_mask = base
    valid = _valid(session, storage, scan, shape)
    # Everything above depends on the base alone; the head is read only now, so the window in
    # which another save can overtake this one is the merge, the encoding and the write.
    # On SQLite the first attempt prepares outside any lock (its write lock is the whole
    # database's) and wins only if the head did not move meanwhile; a retry takes the lock
    # (BEGIN IMMEDIATE) and merges under it, so busy scans do not spin. On PostgreSQL the lock
    # is the scan row's alone (FOR UPDATE), so a merging save takes it at once: with several
    # server processes on one busy scan, optimistic tries there waste their merge and encoding
    # on every collision and tip the CPU into a queue.
    lock_first = merge and session.get_bind().dialect.name != "sqlite"
    # from here on only the id: SQLite's write transaction expires the scan (begin_write), and
    # reading it again would hold the database's write lock for one more query
    scan_id = scan.id
    with _turn(scan_id):
        head_version = scan.head_version if lock_first else _read_head(session, scan_id)
        head_row: LabelVersion | None = None  # read with the lock where it could be
        if not merge and head_version != base_version:
            _stale(scan_id, head_version)
        for attempt in range(_MERGE_ATTEMPTS):
            locked = merge and (attempt > 0 or lock_first)
            if locked:
                head_version, head_row = _lock_head(session, scan_id)
            try:
                row = _attempt(
                    session,
                    storage,
                    scan_id=scan_id,
                    shape=shape,
                    valid=valid,
                    base_row=base_row,
                    base_mask=base_mask,
                    base_version=base_version,
                    head_version=head_version,
                    head_row=head_row,
                    mask=mask,
                    verified=verified,
                    edit=edit,
                    mask_png=mask_png if attempt == 0 else None,
                    counts=counts if attempt == 0 else None,
                    locked=locked,
                    fields={
                        "author_id": author_id,
                        "source": source,
                        "reverted_from": reverted_from,
                        "model_version_id": model_version_id,
                        "message": message,
                    },
                )
            except BaseException:
                if locked:
                    session.rollback()
                raise
            if row is not None:
                scan.head_version = row.version
                return row
            current = session.scalar(sa.select(Scan.head_version).where(Scan.id == scan_id))
            if current is None:
                raise NotFound(f"scan {scan_id} does not exist")
            if not merge:
                _stale(scan_id, current)
            head_version = current
        _stale(scan_id, head_version)
        raise AssertionError  # unreachable: _stale raises


_turns: dict[int, threading.Lock] = {}
_turns_guard = threading.Lock()


def _turn(scan_id: int) -> threading.Lock:
    """This process's lock of a scan's saves. Its threads take turns from reading the head to
    the commit, so they never overtake each other and redo a merge; only saves in other
    processes can, and the conditional UPDATE settles those."""
    with _turns_guard:
        return _turns.setdefault(scan_id, threading.Lock())


def _read_head(session: Session, scan_id: int) -> int:
    """The scan's head version as committed now: a read transaction still open would show
    SQLite's snapshot from its start, so it is ended first (it holds no writes)."""
    if session.in_transaction():
        session.commit()
    head = session.scalar(sa.select(Scan.head_version).where(Scan.id == scan_id))
    if head is None:
        raise NotFound(f"scan {scan_id} does not exist")
    return int(head)


def _lock_head(session: Session, scan_id: int) -> tuple[int, LabelVersion | None]:
    """Start the write transaction holding the scan's head: its current version and, in the
    same round trip, that version's row (None where the row read is not that version's: a
    head that moved while this waited for the lock is read again by the caller)."""
    if session.get_bind().dialect.name == "sqlite":
        begin_write(session)
    # On PostgreSQL the reads of this save so far (READ COMMITTED: no snapshot is held) and its
    # writes share one transaction: ending the reads first would cost two round trips.
    found = session.execute(
        sa.select(Scan.head_version, LabelVersion)
        .select_from(Scan)
        .outerjoin(
            LabelVersion,
            sa.and_(LabelVersion.scan_id == Scan.id, LabelVersion.version == Scan.head_version),
        )
        .where(Scan.id == scan_id)
        .with_for_update(of=Scan)
    ).one_or_none()
    if found is None:
        session.rollback()
        raise NotFound(f"scan {scan_id} does not exist")
    head, row = int(found[0]), found[1]
    return head, row if row is not None and row.version == head else None


_valid_cache: dict[tuple[int, int, str, str], str | None] = {}  # a small entry per scan


def _valid(session: Session, storage: Storage, scan: Scan, shape: tuple[int, int]) -> np.ndarray:
    """(H, W) bool pixels with a point. A scan with label versions is never projected again
    (``scans.set_position`` refuses), so its winner map's blob is looked up once per process;
    the key names the scan row itself (SQLite may give a deleted scan's id to a new one)."""
    key = (scan.id, scan.project_id, scan.source_sha256, scan.created_at.isoformat())
    if scan.head_version and key in _valid_cache:
        winner = _valid_cache[key]
    else:
        winner = artefacts_service.scan_blobs(session, scan_id=scan.id).get("winner.npy")
        if scan.head_version:
            _valid_cache[key] = winner
    return artefacts_service.valid_mask(storage, winner, shape)


def _attempt(
    session: Session,
    storage: Storage,
    *,
    scan_id: int,
    shape: tuple[int, int],
    valid: np.ndarray,
    base_row: LabelVersion | None,
    base_mask: np.ndarray,
    base_version: int,
    head_version: int,
    head_row: LabelVersion | None,
    mask: np.ndarray,
    verified: np.ndarray | None,
    edit: Edit | None,
    mask_png: bytes | None,
    counts: list[int] | None,
    locked: bool,
    fields: dict[str, object],
) -> LabelVersion | None:
    """One try of ``save_version`` onto ``head_version`` (``head_row``: its row if read with
    the lock, else None): merged if it is past the base."""
    out, out_verified = mask, verified
    if head_version == base_version:
        head_row = base_row
        prev = base_mask
        changed_at = np.flatnonzero(prev.ravel() != mask.ravel())
    else:
        if head_row is None or head_row.version != head_version:
            head_row = get_version(session, scan_id=scan_id, version=head_version)
        prev = recent_masks.get(storage, head_row)
        out, changed_at = label_merge.three_way(
            base_mask,
            mask,
            prev,
            scan_id=scan_id,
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
    return _append(
        session,
        storage,
        scan_id=scan_id,
        head_row=head_row,
        head_version=head_version,
        mask=out,
        verified=out_verified,
        valid=valid,
        fields=fields,
        edit=edit,
        changed=(prev, changed_at),
        mask_png=mask_png,
        counts=counts,
        locked=locked,
    )


def _append(
    session: Session,
    storage: Storage,
    *,
    scan_id: int,
    head_row: LabelVersion | None,
    head_version: int,
    mask: np.ndarray,
    verified: np.ndarray | None,
    valid: np.ndarray,
    fields: dict[str, object],
    edit: Edit | None,
    changed: tuple[np.ndarray, np.ndarray],
    mask_png: bytes | None,
    counts: list[int] | None,
    locked: bool,
) -> LabelVersion | None:
    """Insert version ``head_version + 1`` if the head is still ``head_version``, else None
    (``locked``: the write transaction holding the head is open already).

    ``mask``, ``verified``: the final (H, W) content; ``valid``: (H, W) bool pixels with a point.
    ``changed``: the (H, W) mask of the version it follows and the flat indices of the pixels
    this save changed (``mask`` equals it elsewhere).
    """
    n_valid = max(int(np.count_nonzero(valid)), 1)
    counts, labelled = _tallies(head_row, changed, mask, valid, counts)
    mask_bytes = mask_png if mask_png is not None else encode_png(mask)
    verified_bytes, verified_sha = None, None
    if verified is None:  # unchanged: the head's mask and count
        verified_sha = None if head_row is None else head_row.verified_sha256
        n_verified = 0 if head_row is None else head_row.verified_pixels
    else:
        verified_bytes = encode_png(verified.astype(np.uint8))
        n_verified = int(np.count_nonzero(valid & verified))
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
            scan_id=scan_id,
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
            changed=int(changed[1].size),
            locked=locked,
        )
    finally:
        for w in writers:
            w.discard()
    if row is not None:
        recent_masks.share(storage, row, mask)
    return row


def _tallies(
    head_row: LabelVersion | None,
    changed: tuple[np.ndarray, np.ndarray],
    mask: np.ndarray,
    valid: np.ndarray,
    counts: list[int] | None,
) -> tuple[list[int], int]:
    """(256-bin class histogram, labelled pixels with a point) of ``mask``: the head row's
    tallies moved by the changed pixels alone (a stroke touches a few hundred of 777,600), or
    counted over the whole mask where there is no head row to start from."""
    if head_row is None or counts is not None:
        full = class_counts(mask) if counts is None else counts
        return full, int(np.count_nonzero(valid & (mask != UNLABELLED)))
    prev, at = changed
    before, after = prev.ravel()[at], mask.ravel()[at]
    moved = np.bincount(after, minlength=256) - np.bincount(before, minlength=256)
    tally = [0] * 256
    for key, n in head_row.class_counts.items():
        tally[int(key)] = int(n)
    on_point = valid.ravel()[at]
    labelled = (
        head_row.labelled_pixels
        + int(np.count_nonzero(on_point & (after != UNLABELLED)))
        - int(np.count_nonzero(on_point & (before != UNLABELLED)))
    )
    return [n + int(d) for n, d in zip(tally, moved, strict=True)], labelled


def _insert(
    session: Session,
    *,
    scan_id: int,
    head_version: int,
    writers: list[BlobWriter],
    verified_sha: str | None,
    fractions: tuple[float, float],
    values: dict[str, object],
    edit: Edit | None,
    changed: int,
    locked: bool,
) -> LabelVersion | None:
    """The write transaction of ``_append``: advance the head if it is still ``head_version``,
    commit the blob writers (mask, then verified if given), insert the row; None if it moved."""
    if not locked:
        begin_write(session)
    new = head_version + 1
    moved = session.execute(
        sa.update(Scan)
        .where(Scan.id == scan_id, Scan.head_version == head_version)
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
        scan_id=scan_id,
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
                scan_id=scan_id,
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
