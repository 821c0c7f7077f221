"""Presence on a scan: heartbeats of open annotate views, and who else is there (painting or
looking), so people see each other before their edits meet."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Body, Response, status
from pydantic import BaseModel, ConfigDict, Field

from ..deps import ScanMember, SessionDep, StorageDep
from ..errors import PROBLEM_RESPONSES, Problem, Responses
from ..services import presence as service
from ..services import scans as scans_service
from .params import PathId

router = APIRouter(prefix="/scans/{scan_id}/presence", tags=["labels"], responses=PROBLEM_RESPONSES)
NOT_FOUND: Responses = {404: {"model": Problem, "description": "unknown scan"}}


class Heartbeat(BaseModel):
    model_config = ConfigDict(extra="forbid")
    painted_s_ago: Annotated[float, Field(ge=0, le=10**9)] | None = Field(
        None, description="seconds since this view's last edit; none yet: null"
    )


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
        storage, scan_id=scan_id, user_id=user.id, user=user.name, painted_s_ago=body.painted_s_ago
    )
    others = [p for p in service.present(storage, scan_id=scan_id) if p.user_id != user.id]
    return [PresentRead(**vars(p)) for p in others]


@router.delete("", status_code=status.HTTP_204_NO_CONTENT, responses=NOT_FOUND)
def leave(scan_id: PathId, user: ScanMember, storage: StorageDep) -> Response:
    """I closed the scan."""
    service.leave(storage, scan_id=scan_id, user_id=user.id)
    return Response(status_code=status.HTTP_204_NO_CONTENT)
