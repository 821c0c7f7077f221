"""Presence on a scan: heartbeats of open annotate views, and who else is there (painting or
looking), so people see each other before their edits meet; also as Server-Sent Events."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from typing import Annotated

from fastapi import APIRouter, Body, Query, Request, Response, status
from fastapi.sse import EventSourceResponse, ServerSentEvent
from pydantic import BaseModel, ConfigDict, Field
from starlette.concurrency import run_in_threadpool

from ..deps import ScanMember, ScanStreamMember, SessionDep, SettingsDep, StorageDep
from ..errors import PROBLEM_RESPONSES, Problem, Responses
from ..services import presence as service
from ..services import scans as scans_service
from .params import PathId

router = APIRouter(prefix="/scans/{scan_id}/presence", tags=["labels"], responses=PROBLEM_RESPONSES)
NOT_FOUND: Responses = {404: {"model": Problem, "description": "unknown scan"}}
ViewId = Annotated[str, Field(pattern=r"^[0-9A-Za-z_-]{8,64}$")]
VIEW_DOC = "this open view's own random id: once it has left, its late heartbeats are refused"


class Heartbeat(BaseModel):
    model_config = ConfigDict(extra="forbid")
    painted_s_ago: Annotated[float, Field(ge=0, le=10**9)] | None = Field(
        None, description="seconds since this view's last edit; none yet: null"
    )
    view: ViewId | None = Field(None, description=VIEW_DOC)


class PresentRead(BaseModel):
    user_id: int
    user: str
    painting: bool = Field(description=f"edited in the last {service.PAINTING_S:g} s")
    seen_s: float = Field(description="seconds since their last heartbeat")


@router.get("", response_model=list[PresentRead], responses=NOT_FOUND)
def who(
    scan_id: PathId, user: ScanMember, session: SessionDep, storage: StorageDep
) -> list[PresentRead]:
    """Everyone with the scan open now (a heartbeat in the last 30 s), painting first."""
    scans_service.get_scan(session, scan_id=scan_id)
    return [PresentRead(**vars(p)) for p in service.present(storage, scan_id=scan_id)]


@router.put("", response_model=list[PresentRead], responses=NOT_FOUND)
def heartbeat(
    scan_id: PathId,
    user: ScanMember,
    session: SessionDep,
    storage: StorageDep,
    body: Annotated[Heartbeat, Body()],
) -> list[PresentRead]:
    """I have the scan open (send every few seconds); answers with the others who do."""
    scans_service.get_scan(session, scan_id=scan_id)
    service.beat(
        storage,
        scan_id=scan_id,
        user_id=user.id,
        user=user.name,
        painted_s_ago=body.painted_s_ago,
        view=body.view,
    )
    others = [p for p in service.present(storage, scan_id=scan_id) if p.user_id != user.id]
    return [PresentRead(**vars(p)) for p in others]


@router.delete("", status_code=status.HTTP_204_NO_CONTENT, responses=NOT_FOUND)
def leave(
    scan_id: PathId,
    user: ScanMember,
    storage: StorageDep,
    view: Annotated[ViewId | None, Query(description=VIEW_DOC)] = None,
) -> Response:
    """I closed the scan."""
    service.leave(storage, scan_id=scan_id, user_id=user.id, view=view)
    return Response(status_code=status.HTTP_204_NO_CONTENT)


@router.get(
    "/events",
    response_class=EventSourceResponse,
    responses={
        200: {"description": "`presence` events: the others on the scan (a PresentRead list)"},
        **NOT_FOUND,
    },
)
async def presence_events(
    scan_id: PathId,
    user: ScanStreamMember,  # also answers 404 for an unknown scan
    request: Request,
    storage: StorageDep,
    settings: SettingsDep,
) -> AsyncIterator[ServerSentEvent]:
    """The others with the scan open, as Server-Sent Events: a ``presence`` event at once, then
    one whenever someone arrives, leaves, or starts or stops painting (not as ``seen_s`` grows).
    Heartbeats are files, so this re-reads them every ``sse_poll_s``; after 15 s without an event
    a ``: ping`` comment keeps proxies from closing the stream. May pass ``?access_token=``."""
    me = user.id

    def others() -> list[PresentRead]:
        found = service.present(storage, scan_id=scan_id)
        return [PresentRead(**vars(p)) for p in found if p.user_id != me]

    last: set[tuple[int, bool]] | None = None
    seq = 0
    # a server on ASGI spec 2.3 (uvicorn) cancels this on disconnect; on 2.4 the check ends it
    while not await request.is_disconnected():
        current = await run_in_threadpool(others)
        state = {(p.user_id, p.painting) for p in current}
        if state != last:
            seq += 1
            yield ServerSentEvent(data=current, event="presence", id=str(seq))
            last = state
        await asyncio.sleep(settings.sse_poll_s)
