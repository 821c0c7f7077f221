"""Annotation events: recorded with each save (see labels.save_version) or posted on their own
(time spent looking, per-tool breakdowns), and read back for effort studies."""

from __future__ import annotations

import sqlalchemy as sa
from sqlalchemy.orm import Session

from ..db import AnnotationEvent, Scan, User
from ..db.session import begin_write
from ..errors import NotFound
from ..schemas.events import EventCreate


def add_events(
    session: Session, *, scan_id: int, user: User, events: list[EventCreate]
) -> list[AnnotationEvent]:
    if session.get(Scan, scan_id) is None:
        raise NotFound(f"scan {scan_id} does not exist")
    begin_write(session)
    rows = [AnnotationEvent(user_id=user.id, scan_id=scan_id, **e.model_dump()) for e in events]
    session.add_all(rows)
    session.commit()
    return rows


def list_events(
    session: Session, *, scan_id: int, user_id: int | None, limit: int, offset: int
) -> list[AnnotationEvent]:
    if session.get(Scan, scan_id) is None:
        raise NotFound(f"scan {scan_id} does not exist")
    q = sa.select(AnnotationEvent).where(AnnotationEvent.scan_id == scan_id)
    if user_id is not None:
        q = q.where(AnnotationEvent.user_id == user_id)
    return list(session.scalars(q.order_by(AnnotationEvent.id).limit(limit).offset(offset)))
