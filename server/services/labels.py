"""Label versions: the current mask and verified files, revert, accepting the ensemble's
pseudo-label, the whole mask a compact save (a patch, a pixel list) means; reading and saving
versions live in ``label_history`` and ``label_save`` and are named here too, where callers look
for them."""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from sqlalchemy.orm import Session

from spherelabel.scan import UNLABELLED

from ..db import LabelSource, LabelVersion, Scan
from ..errors import Invalid
from ..schemas.labels import AcceptRequest, PixelSave, Region
from ..storage import Storage
from . import artefacts as artefacts_service
from . import label_merge
from . import predictions as predictions_service
from . import projects as projects_service
from .label_files import check_class_ids, encode_png, etag
from .label_history import empty_mask as empty_mask
from .label_history import get_version as get_version
from .label_history import head as head
from .label_history import history as history
from .label_history import load_mask as load_mask
from .label_history import load_verified as load_verified
from .label_history import mask_of as mask_of
from .label_history import provenance as provenance
from .label_history import require_ready as require_ready
from .label_save import Edit as Edit
from .label_save import check_base as check_base
from .label_save import save_version as save_version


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


@dataclass
class Patched:
    """What a compact save means, with what was read to build it (``save_version`` reuses it)."""

    mask: np.ndarray  # (H, W) uint8 class ids, 255 = unlabelled: the base with the edit
    verified: np.ndarray | None  # (H, W) bool, or None: verified pixels unchanged
    base: tuple[LabelVersion | None, np.ndarray]  # the base's row (None: version 0) and mask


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
) -> Patched:
    """The whole mask (and verified mask) a compact save means: its base version's with the patch
    written at (row0, col0) (columns wrap around); ``save_version(merge=True)`` takes it from there.

    Args:
        patch: (h, w) uint8 class ids of the changed region (already validated).
        verified_patch: (h, w) bool of the same region, or None (verified pixels unchanged).
    """
    shape = require_ready(scan)
    if verified_patch is not None and verified_patch.shape != patch.shape:
        raise Invalid(
            f"the verified patch is {verified_patch.shape[1]}×{verified_patch.shape[0]} pixels,"
            f" the mask patch {patch.shape[1]}×{patch.shape[0]}: they cover one region",
            code="wrong_size",
        )
    base_row, base_mask = _compact_base(session, storage, scan, base_version)
    mask = label_merge.apply_patch(base_mask, patch, row0, col0)
    verified = None
    if verified_patch is not None:
        verified = label_merge.apply_patch(
            load_verified(storage, base_row, shape), verified_patch, row0, col0
        )
    return Patched(mask, verified, (base_row, base_mask))


def with_pixels(
    session: Session, storage: Storage, *, scan: Scan, base_version: int, body: PixelSave
) -> Patched:
    """The whole mask (and verified mask) a pixel-list save means: its base version's with the
    listed pixels set, as ``patched`` does for a region (verified None where ``body.verified`` is
    null: unchanged). 422 for a pixel off the grid, an unknown class id, or a pixel listed twice
    with different classes."""
    shape = require_ready(scan)
    at = label_merge.pixel_index(
        shape, np.asarray(body.rows, dtype=np.int64), np.asarray(body.cols, dtype=np.int64)
    )
    if body.classes is None:
        values = np.full(at.size, body.class_id, dtype=np.uint8)
    else:
        values = np.asarray(body.classes, dtype=np.uint8)
        label_merge.check_unique(at, values, shape, "classes")
    num_classes = len(scan.project.class_schema["classes"])
    check_class_ids(values, num_classes=num_classes, what="pixel list")
    base_row, base_mask = _compact_base(session, storage, scan, base_version)
    mask = label_merge.apply_pixels(base_mask, at, values)
    verified = None
    if body.verified is not None:
        verified = label_merge.apply_pixels(
            load_verified(storage, base_row, shape), at, np.full(at.size, body.verified)
        )
    return Patched(mask, verified, (base_row, base_mask))


def _compact_base(
    session: Session, storage: Storage, scan: Scan, base_version: int
) -> tuple[LabelVersion | None, np.ndarray]:
    """The version a compact save is written over (None before the first save) and its (H, W)
    uint8 mask; a base past the head is a 409 stale_version."""
    if base_version > scan.head_version:
        check_base(scan, base_version)
    row = get_version(session, scan_id=scan.id, version=base_version) if base_version else None
    return row, mask_of(storage, session, scan, row)
