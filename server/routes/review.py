"""The uncertainty review queue: list by score, add regions, claim, release, resolve, assign."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Header, Query, Response, status

from ..db import ReviewStatus, Role
from ..deps import AnnotatorUser, BodyCurator, ItemCurator, ItemMember, SessionDep, StorageDep
from ..errors import PROBLEM_RESPONSES, Problem, Responses
from ..schemas.ids import MAX_ID
from ..schemas.review import (
    AssignRequest,
    ResolveRequest,
    ReviewItemRead,
    ReviewItemsCreate,
    ReviewSort,
)
from ..services import members as members_service
from ..services import review as service
from .params import PathId

router = APIRouter(prefix="/review", tags=["review"], responses=PROBLEM_RESPONSES)
NOT_FOUND: Responses = {404: {"model": Problem, "description": "unknown item, scan or user"}}
CONFLICT: Responses = {
    409: {"model": Problem, "description": "claimed by someone else, or resolved"}
}


@router.get("", response_model=list[ReviewItemRead])
def list_items(
    response: Response,
    user: AnnotatorUser,
    session: SessionDep,
    project_id: Annotated[int | None, Query(ge=1, le=MAX_ID)] = None,
    scan_id: Annotated[int | None, Query(ge=1, le=MAX_ID)] = None,
    status: ReviewStatus | None = None,
    assignee_id: Annotated[int | None, Query(ge=1, le=MAX_ID)] = None,
    mine: Annotated[bool, Query(description="only items assigned to / claimed by me")] = False,
    min_score: Annotated[float | None, Query(allow_inf_nan=False)] = None,
    class_id: Annotated[
        int | None, Query(ge=0, le=254, description="majority pseudo-label class of the region")
    ] = None,
    sort: ReviewSort = "-score",
    limit: Annotated[int, Query(ge=1, le=1000)] = 50,
    offset: Annotated[int, Query(ge=0, le=MAX_ID)] = 0,
) -> list[ReviewItemRead]:
    """The queue, most uncertain first by default, across the scans of the user's projects
    (a ``project_id`` the user is not a member of is a 404). ``X-Total-Count`` says how many
    items match the filters in all, beyond this page."""
    items, total = service.list_items(
        session,
        user=user,
        project_id=project_id,
        scan_id=scan_id,
        status=status,
        assignee_id=user.id if mine else assignee_id,
        min_score=min_score,
        class_id=class_id,
        sort=sort,
        limit=limit,
        offset=offset,
    )
    response.headers["X-Total-Count"] = str(total)
    return [service.to_read(i) for i in items]


@router.post(
    "",
    response_model=list[ReviewItemRead],
    status_code=status.HTTP_201_CREATED,
    responses={**NOT_FOUND, 422: {"model": Problem}},
)
def add_items(
    body: ReviewItemsCreate, user: BodyCurator, session: SessionDep, storage: StorageDep
) -> list[ReviewItemRead]:
    """Add regions to the queue (predict jobs do this from the uncertainty maps); each gets the
    majority class of the pseudo-label inside it when the scan has a prediction."""
    members_service.require_for(
        session, user=user, scope="scan", ident=body.scan_id, role=Role.curator
    )
    items = service.add_items(
        session,
        storage,
        scan_id=body.scan_id,
        model_version_id=body.model_version_id,
        items=body.items,
    )
    return [service.to_read(i) for i in items]


@router.get("/{item_id}", response_model=ReviewItemRead, responses=NOT_FOUND)
def get_item(item_id: PathId, user: ItemMember, session: SessionDep) -> ReviewItemRead:
    return service.to_read(service.get_item(session, item_id=item_id))


@router.post("/{item_id}/claim", response_model=ReviewItemRead, responses={**NOT_FOUND, **CONFLICT})
def claim(item_id: PathId, user: ItemMember, session: SessionDep) -> ReviewItemRead:
    """Take an open item (or one assigned to you); 409 if someone else holds it."""
    return service.to_read(service.claim(session, item_id=item_id, user=user))


@router.post(
    "/{item_id}/release", response_model=ReviewItemRead, responses={**NOT_FOUND, **CONFLICT}
)
def release(item_id: PathId, user: ItemMember, session: SessionDep) -> ReviewItemRead:
    """Put a claimed item back into the queue."""
    return service.to_read(service.release(session, item_id=item_id, user=user))


@router.post(
    "/{item_id}/resolve",
    response_model=ReviewItemRead,
    responses={**NOT_FOUND, **CONFLICT, 428: {"model": Problem}},
)
def resolve(
    item_id: PathId,
    body: ResolveRequest,
    user: ItemMember,
    session: SessionDep,
    storage: StorageDep,
    if_match: Annotated[
        str | None, Header(description="with accept_pseudo: the label version it is based on")
    ] = None,
) -> ReviewItemRead:
    """Close an item: accepted (optionally saving the pseudo-label in the region), corrected
    (name the label version holding the fix) or skipped."""
    base = None
    if body.accept_pseudo:
        from ..services.label_files import parse_if_match

        base = parse_if_match(if_match)
    item = service.resolve(
        session,
        storage,
        item_id=item_id,
        user=user,
        resolution=body.resolution,
        label_version=body.label_version,
        accept_pseudo=body.accept_pseudo,
        base_version=base,
        note=body.note,
    )
    return service.to_read(item)


@router.post(
    "/{item_id}/assign", response_model=ReviewItemRead, responses={**NOT_FOUND, **CONFLICT}
)
def assign(
    item_id: PathId, body: AssignRequest, user: ItemCurator, session: SessionDep
) -> ReviewItemRead:
    """Send an item to a member of its project (curators); 422 for a non-member."""
    return service.to_read(service.assign(session, item_id=item_id, user_id=body.user_id))
