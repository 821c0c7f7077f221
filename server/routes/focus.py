"""The 2D <-> 3D focus channel of a scan: the annotate canvas and the 3D viewer (two processes)
post what the other should show and long-poll for what the other posted."""

from __future__ import annotations

import asyncio
import time
from typing import Annotated

from fastapi import APIRouter, Query, Response, status
from starlette.concurrency import run_in_threadpool

from ..deps import ScanMember, SessionDep, SettingsDep
from ..errors import PROBLEM_RESPONSES, Problem, Responses
from ..schemas.focus import FocusCreate, FocusKind, FocusRead
from ..schemas.ids import MAX_ID
from ..services import focus as service
from ..services import scans as scans_service
from .params import PathId

router = APIRouter(prefix="/scans/{scan_id}/focus", tags=["scans"], responses=PROBLEM_RESPONSES)
NOT_FOUND: Responses = {404: {"model": Problem, "description": "unknown scan"}}
POLL_S = 0.2


def _check_scan(session: SessionDep, scan_id: int) -> None:
    """404 for an unknown scan; then end the read, so a long poll holds no connection."""
    scans_service.get_scan(session, scan_id=scan_id)
    session.rollback()


@router.post("", response_model=FocusRead, status_code=status.HTTP_201_CREATED, responses=NOT_FOUND)
def post_focus(
    scan_id: PathId, focus: FocusCreate, user: ScanMember, session: SessionDep,
    settings: SettingsDep,
) -> FocusRead:  # fmt: skip
    """Publish a region (for the viewer to highlight) or a pixel (for the canvas to centre on)."""
    scans_service.get_scan(session, scan_id=scan_id)
    return service.post_focus(settings.data_dir, scan_id=scan_id, user=user.name, focus=focus)


@router.get(
    "",
    response_model=FocusRead,
    responses={**NOT_FOUND, 204: {"description": "nothing newer than `after` within `wait`"}},
)
async def get_focus(
    scan_id: PathId,
    user: ScanMember,
    session: SessionDep,
    settings: SettingsDep,
    kind: Annotated[FocusKind, Query(description="which focus to wait for")],
    after: Annotated[int, Query(ge=0, le=MAX_ID, description="last seq seen")] = 0,
    wait: Annotated[float, Query(ge=0, le=25, description="long-poll up to this many s")] = 0,
) -> FocusRead | Response:
    """The scan's latest focus of ``kind`` with ``seq > after``; waits up to ``wait`` seconds for
    one (long poll), else 204."""
    await run_in_threadpool(_check_scan, session, scan_id)
    deadline = time.monotonic() + wait
    while True:
        row = service.latest_focus(settings.data_dir, scan_id=scan_id, kind=kind, after=after)
        if row is not None:
            return row
        if time.monotonic() >= deadline:
            return Response(status_code=status.HTTP_204_NO_CONTENT)
        await asyncio.sleep(POLL_S)
