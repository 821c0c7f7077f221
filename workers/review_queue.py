"""Review items from a scan's ensemble uncertainty: rebuilt per scan, resolved work never undone.

``spherelabel.review`` cuts the regions out of the mutual-information map and scores them; this
module turns them into ``review_items`` rows. Rebuilding a scan's queue (one transaction):

- open items nobody is assigned to are replaced (they belong to an older prediction);
- claimed, assigned and resolved items are kept as they are;
- a new region is not raised when ``max_overlap`` or more of its pixels lie in the box of a kept
  item, so a region a curator accepted, corrected or skipped does not come back with the next
  model version (pixels people labelled are excluded from the regions already).

Rows store the server's box convention: half-open ``[row0, row1) × [col0, col1)`` with ``col1``
past the grid width when the box crosses the azimuth seam.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import sqlalchemy as sa
from sqlalchemy.orm import Session

from server.db import ReviewItem, ReviewStatus
from server.db.session import begin_write
from spherelabel.review import ReviewRegion


@dataclass(frozen=True)
class QueueUpdate:
    added: int
    replaced: int
    kept: int
    suppressed: int


def box_mask(item: ReviewItem, shape: tuple[int, int]) -> np.ndarray:
    """(H, W) bool of an item's box; columns past W wrap around."""
    h, w = shape
    out = np.zeros(shape, dtype=bool)
    cols = np.arange(item.col0, min(item.col1, item.col0 + w)) % w
    out[item.row0 : min(item.row1, h), cols] = True
    return out


def overlap(region: ReviewRegion, box: np.ndarray) -> float:
    """Share of the region's pixels inside ``box`` ((H, W) bool)."""
    full = region.full_mask(box.shape[0])
    area = int(full.sum())
    return 0.0 if area == 0 else float((full & box).sum() / area)


def rebuild_scan_queue(
    session: Session,
    *,
    project_id: int,
    scan_id: int,
    model_version_id: int | None,
    regions: Sequence[ReviewRegion],
    shape: tuple[int, int],
    max_overlap: float = 0.5,
) -> QueueUpdate:
    """Replace the scan's open, unassigned items by ``regions`` (module docstring)."""
    begin_write(session)
    items = list(session.scalars(sa.select(ReviewItem).where(ReviewItem.scan_id == scan_id)))
    stale = [i for i in items if i.status is ReviewStatus.open and i.assignee_id is None]
    kept = [i for i in items if i not in stale]
    boxes = [box_mask(i, shape) for i in kept]
    if stale:
        session.execute(sa.delete(ReviewItem).where(ReviewItem.id.in_([i.id for i in stale])))
    added = suppressed = 0
    for r in regions:
        if any(overlap(r, b) >= max_overlap for b in boxes):
            suppressed += 1
            continue
        session.add(
            ReviewItem(
                project_id=project_id,
                scan_id=scan_id,
                model_version_id=model_version_id,
                row0=r.row_start,
                row1=r.row_stop,
                col0=r.col_start,
                col1=r.col_start + r.width,
                score=float(r.score),
                majority_class=r.majority_class,
                status=ReviewStatus.open,
            )
        )
        added += 1
    session.commit()
    return QueueUpdate(added=added, replaced=len(stale), kept=len(kept), suppressed=suppressed)
