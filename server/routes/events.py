"""Annotation events of a scan: post effort records, read them back (curators)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Body, Query, status

from ..deps import ScanCurator, ScanMember, SessionDep
from ..errors import PROBLEM_RESPONSES, Problem, Responses
from ..schemas.events import EventCreate, EventRead
from ..schemas.ids import MAX_ID
from ..services import events as service
from .params import PathId

router = APIRouter(prefix="/scans/{scan_id}/events", tags=["labels"], responses=PROBLEM_RESPONSES)
NOT_FOUND: Responses = {404: {"model": Problem, "description": "unknown scan"}}


@router.post(
    "", response_model=list[EventRead], status_code=status.HTTP_201_CREATED, responses=NOT_FOUND
)
def add_events(
    scan_id: PathId,
    events: Annotated[list[EventCreate], Body(min_length=1, max_length=1000)],
    user: ScanMember,
    session: SessionDep,
) -> list[EventRead]:
    """Record annotation effort (per tool, with or without a save) for the calling user."""
    rows = service.add_events(session, scan_id=scan_id, user=user, events=events)
    return [EventRead.model_validate(r) for r in rows]


@router.get("", response_model=list[EventRead], responses=NOT_FOUND)
def list_events(
    scan_id: PathId,
    user: ScanCurator,
    session: SessionDep,
    user_id: Annotated[int | None, Query(ge=1, le=MAX_ID)] = None,
    limit: Annotated[int, Query(ge=1, le=10_000)] = 1000,
    offset: Annotated[int, Query(ge=0, le=MAX_ID)] = 0,
) -> list[EventRead]:
    """The scan's annotation events (saves and posted ones), oldest first."""
    rows = service.list_events(
        session, scan_id=scan_id, user_id=user_id, limit=limit, offset=offset
    )
    return [EventRead.model_validate(r) for r in rows]
