"""Label masks: the current mask, saving a version (If-Match, 409 on a stale base), history,
any version, revert, accepting the pseudo-label."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, File, Form, Header, Query, Response, UploadFile

from ..db import LabelSource
from ..deps import ScanMember, SessionDep, StorageDep
from ..errors import PROBLEM_RESPONSES, Problem, Responses
from ..schemas.ids import MAX_ID
from ..schemas.labels import AcceptRequest, LabelVersionRead, RevertRequest
from ..services import labels as service
from ..services import scans as scans_service
from .caching import file_response, not_modified
from .params import PathId

router = APIRouter(prefix="/scans/{scan_id}/labels", tags=["labels"], responses=PROBLEM_RESPONSES)
PNG: dict[str, Any] = {
    "content": {"image/png": {}},
    "description": "PNG, uint8 class ids, 255 = unlabelled",
}
NOT_FOUND: Responses = {404: {"model": Problem, "description": "unknown scan or version"}}
SAVE_ERRORS: Responses = {
    **NOT_FOUND,
    409: {"model": Problem, "description": "stale base version (body has current_version)"},
    413: {"model": Problem, "description": "mask too large"},
    422: {"model": Problem, "description": "wrong mask size, unknown class id, not a PNG"},
    428: {"model": Problem, "description": "If-Match missing"},
}
IfMatch = Annotated[
    str | None,
    Header(
        description="the label version the change is based on: the ETag of GET …/labels, e.g. "
        '"v3-0123456789ab" (or just 3; 0 before the first save)',
        examples=['"v3-0123456789ab"'],
    ),
]
IfNoneMatch = Annotated[str | None, Header(description="an ETag: 304 if it is still current")]


def _with_etag(response: Response, row: object) -> LabelVersionRead:
    read = LabelVersionRead.model_validate(row)
    response.headers["ETag"] = service.etag(read.version, read.mask_sha256)
    response.headers["X-Label-Version"] = str(read.version)
    return read


@router.get("", response_class=Response, responses={200: PNG, 304: {}, **NOT_FOUND})
def current_mask(
    scan_id: PathId,
    user: ScanMember,
    session: SessionDep,
    storage: StorageDep,
    if_none_match: IfNoneMatch = None,
) -> Response:
    """The current mask as PNG. ``ETag`` names its version: send it back as If-Match to save."""
    scan = scans_service.get_scan(session, scan_id=scan_id)
    path, tag, version = service.current_mask_file(session, storage, scan)
    extra = {"X-Label-Version": str(version)}
    if not_modified(if_none_match, tag):
        return Response(status_code=304, headers={"ETag": tag, **extra})
    return file_response(path, "image/png", tag, extra=extra)


@router.put("", response_model=LabelVersionRead, responses=SAVE_ERRORS)
def save_mask(
    scan_id: PathId,
    response: Response,
    user: ScanMember,
    session: SessionDep,
    storage: StorageDep,
    mask: Annotated[
        UploadFile, File(description="PNG (mode L or P) of class ids, 255 = unlabelled")
    ],
    if_match: IfMatch = None,
    verified: Annotated[
        UploadFile | None, File(description="PNG, non-zero = verified; omitted: kept from the base")
    ] = None,
    source: Annotated[LabelSource, Form()] = LabelSource.manual,
    message: Annotated[str, Form(max_length=2000)] = "",
    tool: Annotated[str | None, Form(max_length=32, description="brush, fill, lasso, …")] = None,
    active_seconds: Annotated[float | None, Form(ge=0, le=86_400)] = None,
) -> LabelVersionRead:
    """Save a new version of the mask (multipart). If-Match must name the version it was based
    on; if someone saved in between the answer is 409 with ``current_version`` — never a lost
    update."""
    base = service.parse_if_match(if_match)
    scan = scans_service.get_scan(session, scan_id=scan_id)
    shape = service.require_ready(scan)
    service.check_base(scan, base)  # a stale base is answered before the PNG is decoded
    schema = scan.project.class_schema
    data = mask.file.read()
    arr, counts = service.decode_mask(data, shape=shape, num_classes=len(schema["classes"]))
    ver = None if verified is None else service.decode_verified(verified.file.read(), shape=shape)
    edit = None
    if tool is not None or active_seconds is not None:
        edit = service.Edit(tool=tool or "unknown", active_seconds=active_seconds or 0.0)
    row = service.save_version(
        session,
        storage,
        scan=scan,
        base_version=base,
        mask=arr,
        verified=ver,
        author_id=user.id,
        source=source,
        message=message,
        edit=edit,
        mask_png=service.storable_png(data),
        counts=counts,
    )
    return _with_etag(response, row)


@router.get("/verified.png", response_class=Response, responses={200: PNG, **NOT_FOUND})
def current_verified(
    scan_id: PathId, user: ScanMember, session: SessionDep, storage: StorageDep
) -> Response:
    """The current verified-pixel mask as PNG (1 = verified, 0 = not)."""
    scan = scans_service.get_scan(session, scan_id=scan_id)
    path, tag = service.current_verified_file(session, storage, scan)
    return file_response(path, "image/png", tag)


@router.get("/versions", response_model=list[LabelVersionRead], responses=NOT_FOUND)
def history(
    scan_id: PathId,
    user: ScanMember,
    session: SessionDep,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
    offset: Annotated[int, Query(ge=0, le=MAX_ID)] = 0,
) -> list[LabelVersionRead]:
    """Every saved version, newest first."""
    scans_service.get_scan(session, scan_id=scan_id)
    rows = service.history(session, scan_id=scan_id, limit=limit, offset=offset)
    return [LabelVersionRead.model_validate(r) for r in rows]


@router.get("/versions/{version}", response_model=LabelVersionRead, responses=NOT_FOUND)
def get_version(
    scan_id: PathId, version: PathId, user: ScanMember, session: SessionDep
) -> LabelVersionRead:
    return LabelVersionRead.model_validate(
        service.get_version(session, scan_id=scan_id, version=version)
    )


@router.get(
    "/versions/{version}/mask.png", response_class=Response, responses={200: PNG, **NOT_FOUND}
)
def version_mask(
    scan_id: PathId, version: PathId, user: ScanMember, session: SessionDep, storage: StorageDep
) -> Response:
    """The mask of any version as PNG (versions never change: cacheable for good)."""
    row = service.get_version(session, scan_id=scan_id, version=version)
    return file_response(
        storage.path(row.mask_sha256),
        "image/png",
        service.etag(row.version, row.mask_sha256),
        immutable=True,
    )


@router.post("/revert", response_model=LabelVersionRead, responses=SAVE_ERRORS)
def revert(
    scan_id: PathId,
    body: RevertRequest,
    response: Response,
    user: ScanMember,
    session: SessionDep,
    storage: StorageDep,
    if_match: IfMatch = None,
) -> LabelVersionRead:
    """Save the content of an older version as a new version (history is never rewritten)."""
    base = service.parse_if_match(if_match)
    scan = scans_service.get_scan(session, scan_id=scan_id)
    row = service.revert(
        session,
        storage,
        scan=scan,
        base_version=base,
        to_version=body.to_version,
        author_id=user.id,
        message=body.message,
    )
    return _with_etag(response, row)


@router.post("/accept", response_model=LabelVersionRead, responses=SAVE_ERRORS)
def accept_pseudo_label(
    scan_id: PathId,
    body: AcceptRequest,
    response: Response,
    user: ScanMember,
    session: SessionDep,
    storage: StorageDep,
    if_match: IfMatch = None,
) -> LabelVersionRead:
    """Accept the ensemble's pseudo-label inside a region and/or above a confidence, as a new
    version (source ``pseudo``); the accepted pixels count as verified."""
    base = service.parse_if_match(if_match)
    scan = scans_service.get_scan(session, scan_id=scan_id)
    row = service.accept_pseudo(
        session, storage, scan=scan, base_version=base, request=body, author_id=user.id
    )
    return _with_etag(response, row)
