"""The review queue: add regions, list by score, claim (one person at a time), resolve, assign.

Claims are conditional UPDATEs (``WHERE status = 'open' AND (assignee IS NULL OR assignee = me)``),
so two annotators can never hold one item, across processes and databases.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import sqlalchemy as sa
from sqlalchemy.orm import Session

from ..db import Resolution, ReviewItem, ReviewStatus, Role, Scan, User, utcnow
from ..db.session import begin_write, rows_affected
from ..errors import Conflict, Forbidden, Invalid, NotFound
from ..schemas.labels import AcceptRequest, Region
from ..schemas.review import NewItem, ReviewItemRead, ReviewSort
from ..storage import Storage
from . import label_files
from . import labels as labels_service
from . import members as members_service
from . import predictions as predictions_service
from . import users as users_service

_ORDER: dict[str, sa.UnaryExpression[Any]] = {
    "-score": ReviewItem.score.desc(),
    "score": ReviewItem.score.asc(),
    "-created": ReviewItem.id.desc(),
    "created": ReviewItem.id.asc(),
}


def to_read(item: ReviewItem) -> ReviewItemRead:
    return ReviewItemRead(
        id=item.id,
        project_id=item.project_id,
        scan_id=item.scan_id,
        model_version_id=item.model_version_id,
        region=Region(row0=item.row0, col0=item.col0, row1=item.row1, col1=item.col1),
        score=item.score,
        majority_class=item.majority_class,
        status=item.status,
        resolution=item.resolution,
        assignee_id=item.assignee_id,
        claimed_at=item.claimed_at,
        resolved_at=item.resolved_at,
        resolved_by_id=item.resolved_by_id,
        label_version=item.label_version,
        note=item.note,
        created_at=item.created_at,
    )


def _majority_classes(
    session: Session,
    storage: Storage,
    scan: Scan,
    model_version_id: int | None,
    items: list[NewItem],
) -> list[int | None]:
    """Per item, the most frequent pseudo-label class in its region (None without a prediction)."""
    if scan.height is None or scan.width is None:
        return [None] * len(items)
    try:
        pred = predictions_service.find_prediction(
            session, scan=scan, model_version_id=model_version_id
        )
        pseudo = np.asarray(
            predictions_service.prediction_map(
                session, storage, prediction=pred, name="pseudo_label"
            )
        )
    except NotFound:
        return [None] * len(items)
    shape = (scan.height, scan.width)
    out: list[int | None] = []
    for item in items:
        values = pseudo[labels_service.region_mask(item.region, shape)]
        out.append(int(np.bincount(values, minlength=1).argmax()) if values.size else None)
    return out


def add_items(
    session: Session,
    storage: Storage,
    *,
    scan_id: int,
    model_version_id: int | None,
    items: list[NewItem],
) -> list[ReviewItem]:
    scan = session.get(Scan, scan_id)
    if scan is None:
        raise NotFound(f"scan {scan_id} does not exist")
    if scan.height is not None and any(i.region.row0 >= scan.height for i in items):
        raise Invalid(f"a region starts below the last row ({scan.height - 1})", code="bad_region")
    majority = _majority_classes(session, storage, scan, model_version_id, items)
    begin_write(session)
    rows = [
        ReviewItem(
            project_id=scan.project_id,
            scan_id=scan_id,
            model_version_id=model_version_id,
            score=i.score,
            majority_class=m,
            status=ReviewStatus.open,
            **i.region.model_dump(),
        )
        for i, m in zip(items, majority, strict=True)
    ]
    session.add_all(rows)
    session.commit()
    return rows


def list_items(
    session: Session,
    *,
    user: User,
    project_id: int | None,
    scan_id: int | None,
    status: ReviewStatus | None,
    assignee_id: int | None,
    min_score: float | None,
    class_id: int | None = None,
    sort: ReviewSort = "-score",
    limit: int = 50,
    offset: int = 0,
) -> tuple[list[ReviewItem], int]:
    """One page of the items of the projects ``user`` is a member of, and how many match in all;
    NotFound for a ``project_id`` they are not."""
    q = sa.select(ReviewItem)
    if project_id is not None:
        members_service.require(session, user=user, project_id=project_id)
        q = q.where(ReviewItem.project_id == project_id)
    else:
        visible = members_service.visible_project_ids(session, user=user)
        if visible is not None:
            q = q.where(ReviewItem.project_id.in_(visible))
    if scan_id is not None:
        q = q.where(ReviewItem.scan_id == scan_id)
    if status is not None:
        q = q.where(ReviewItem.status == status)
    if assignee_id is not None:
        q = q.where(ReviewItem.assignee_id == assignee_id)
    if min_score is not None:
        q = q.where(ReviewItem.score >= min_score)
    if class_id is not None:
        q = q.where(ReviewItem.majority_class == class_id)
    total = session.scalar(sa.select(sa.func.count()).select_from(q.subquery())) or 0
    q = q.order_by(_ORDER[sort], ReviewItem.id).limit(limit).offset(offset)
    return list(session.scalars(q)), int(total)


def get_item(session: Session, *, item_id: int) -> ReviewItem:
    item = session.get(ReviewItem, item_id)
    if item is None:
        raise NotFound(f"review item {item_id} does not exist")
    return item


def _reload(session: Session, item_id: int) -> ReviewItem:
    item = get_item(session, item_id=item_id)
    session.refresh(item)
    return item


def claim(session: Session, *, item_id: int, user: User) -> ReviewItem:
    begin_write(session)
    res = session.execute(
        sa.update(ReviewItem)
        .where(
            ReviewItem.id == item_id,
            ReviewItem.status == ReviewStatus.open,
            sa.or_(ReviewItem.assignee_id.is_(None), ReviewItem.assignee_id == user.id),
        )
        .values(status=ReviewStatus.claimed, assignee_id=user.id, claimed_at=utcnow())
    )
    session.commit()
    item = _reload(session, item_id)
    mine = item.status is ReviewStatus.claimed and item.assignee_id == user.id
    if rows_affected(res) == 0 and not mine:
        raise Conflict(
            f"review item {item_id} is {item.status.value}"
            + (f" by user {item.assignee_id}" if item.assignee_id else ""),
            status=item.status.value,
            assignee_id=item.assignee_id,
        )
    return item


def release(session: Session, *, item_id: int, user: User) -> ReviewItem:
    """Give a claimed item back to the queue (keeps no assignee)."""
    item = get_item(session, item_id=item_id)
    _may_act(session, item, user)
    begin_write(session)
    session.execute(
        sa.update(ReviewItem)
        .where(ReviewItem.id == item_id, ReviewItem.status == ReviewStatus.claimed)
        .values(status=ReviewStatus.open, assignee_id=None, claimed_at=None)
    )
    session.commit()
    return _reload(session, item_id)


def _curates(session: Session, item: ReviewItem, user: User) -> bool:
    role = members_service.effective_role(session, user=user, project_id=item.project_id)
    return role is not None and role.allows(Role.curator)


def _may_act(session: Session, item: ReviewItem, user: User) -> bool:
    """Whether ``user`` curates the item's project; Forbidden unless they curate it or hold it."""
    if item.status is ReviewStatus.resolved:
        raise Conflict(f"review item {item.id} is resolved already", status="resolved")
    curator = _curates(session, item, user)
    if item.assignee_id != user.id and not curator:
        raise Forbidden(f"review item {item.id} is not claimed by {user.name!r}")
    return curator


def resolve(
    session: Session,
    storage: Storage,
    *,
    item_id: int,
    user: User,
    resolution: Resolution,
    label_version: int | None,
    accept_pseudo: bool,
    base_version: int | None,
    note: str,
) -> ReviewItem:
    """Close an item. ``accept_pseudo`` (with ``accepted``) saves the pseudo-label inside the
    region as a new label version based on ``base_version``."""
    item = get_item(session, item_id=item_id)
    curator = _may_act(session, item, user)
    if item.status is not ReviewStatus.claimed and not curator:
        raise Conflict(f"claim review item {item_id} before resolving it", status=item.status.value)
    if accept_pseudo and resolution is not Resolution.accepted:
        raise Invalid("accept_pseudo goes with resolution 'accepted'")
    if label_version is not None:
        labels_service.get_version(session, scan_id=item.scan_id, version=label_version)
    if accept_pseudo:
        scan = session.get(Scan, item.scan_id)
        assert scan is not None  # the item's foreign key cascades with the scan
        base = label_files.parse_if_match(None if base_version is None else str(base_version))
        region = Region(row0=item.row0, col0=item.col0, row1=item.row1, col1=item.col1)
        row = labels_service.accept_pseudo(
            session,
            storage,
            scan=scan,
            base_version=base,
            request=AcceptRequest(
                model_version_id=item.model_version_id,
                region=region,
                min_confidence=None,
                only_unlabelled=False,
                message=f"review item {item_id} accepted",
            ),
            author_id=user.id,
        )
        label_version = row.version
    begin_write(session)
    res = session.execute(
        sa.update(ReviewItem)
        .where(ReviewItem.id == item_id, ReviewItem.status != ReviewStatus.resolved)
        .values(
            status=ReviewStatus.resolved,
            resolution=resolution,
            resolved_at=utcnow(),
            resolved_by_id=user.id,
            label_version=label_version,
            note=note,
        )
    )
    session.commit()
    if rows_affected(res) == 0:
        raise Conflict(f"review item {item_id} was resolved meanwhile", status="resolved")
    return _reload(session, item_id)


def assign(session: Session, *, item_id: int, user_id: int | None) -> ReviewItem:
    """Hand an open item to a member of its project (it stays open until they claim it); None
    unassigns."""
    item = get_item(session, item_id=item_id)
    if user_id is not None:
        assignee = users_service.get_user(session, user_id=user_id)
        if not members_service.is_member(session, user_id=user_id, project_id=item.project_id):
            raise Invalid(
                f"{assignee.name!r} is not a member of project {item.project_id}: add them first",
                code="not_a_member",
            )
    if item.status is ReviewStatus.resolved:
        raise Conflict(f"review item {item_id} is resolved already", status="resolved")
    begin_write(session)
    session.execute(
        sa.update(ReviewItem)
        .where(ReviewItem.id == item_id)
        .values(assignee_id=user_id, status=ReviewStatus.open, claimed_at=None)
    )
    session.commit()
    return _reload(session, item_id)
