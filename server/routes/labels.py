"""Label masks: the current mask, saving a version (If-Match; a stale base is merged onto the
head, 409 only where both sides changed a pixel differently), a compact save of the changed
region or of a pixel list, history, any version, revert, accepting the pseudo-label."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, File, Form, Header, Query, Response, UploadFile
from sqlalchemy.orm import Session

from ..db import LabelSource, LabelVersion, Scan, User
from ..deps import ScanMember, SessionDep, StorageDep
from ..errors import PROBLEM_RESPONSES, Problem, Responses
from ..schemas.ids import MAX_ID
from ..schemas.labels import AcceptRequest, LabelVersionRead, PixelSave, RevertRequest
from ..services import label_files as files
from ..services import labels as service
from ..services import scans as scans_service
from ..storage import Storage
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
    409: {
        "model": Problem,
        "description": "merge_conflict: pixels changed differently on both sides since the base"
        " (conflict_pixels, conflict_region, current_version); stale_version: a stale base"
        " where no merge applies (current_version)",
    },
    413: {"model": Problem, "description": "mask too large"},
    422: {
        "model": Problem,
        "description": "wrong mask size, unknown class id, not a PNG; a pixel off the grid or"
        " listed twice with different classes",
    },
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


def _with_etag(response: Response, row: object, based_on: int | None = None) -> LabelVersionRead:
    read = LabelVersionRead.model_validate(row)
    if based_on is not None:
        read.based_on = based_on
        read.merged = based_on != (read.parent_version or 0)
    response.headers["ETag"] = files.etag(read.version, read.mask_sha256)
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


Merge = Annotated[
    bool,
    Form(
        description="on a stale base, merge the changes onto the head (default); false: 409"
        " stale_version whenever someone saved since the base"
    ),
]
Tool = Annotated[str | None, Form(max_length=32, description="brush, fill, lasso, …")]
ActiveSeconds = Annotated[float | None, Form(ge=0, le=86_400)]
Source = Annotated[LabelSource, Form()]
Message = Annotated[str, Form(max_length=2000)]


def _edit(tool: str | None, active_seconds: float | None) -> service.Edit | None:
    if tool is None and active_seconds is None:
        return None
    return service.Edit(tool=tool or "unknown", active_seconds=active_seconds or 0.0)


def _save_target(
    session: Session, scan_id: int, if_match: str | None, merge: bool
) -> tuple[int, Scan, tuple[int, int]]:
    """The base version a save names, its scan and the grid; a base that cannot be saved on
    (strict and stale, or ahead of the head) is answered before any PNG is decoded."""
    base = files.parse_if_match(if_match)
    scan = scans_service.get_scan(session, scan_id=scan_id)
    shape = service.require_ready(scan)
    if not merge or base > scan.head_version:
        service.check_base(scan, base)
    return base, scan, shape


def _save_compact(
    session: Session,
    storage: Storage,
    scan: Scan,
    base: int,
    edited: service.Patched,
    *,
    user: User,
    source: LabelSource,
    message: str,
    edit: service.Edit | None,
    merge: bool,
) -> LabelVersion:
    """Save what a compact body (a region or a pixel list) means over version ``base``."""
    return service.save_version(
        session,
        storage,
        scan=scan,
        base_version=base,
        mask=edited.mask,
        verified=edited.verified,
        author_id=user.id,
        source=source,
        message=message,
        edit=edit,
        merge=merge,
        base=edited.base,
    )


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
    source: Source = LabelSource.manual,
    message: Message = "",
    tool: Tool = None,
    active_seconds: ActiveSeconds = None,
    merge: Merge = True,
) -> LabelVersionRead:
    """Save a new version of the mask (multipart). If-Match names the version it was based on.
    If someone saved in between, the pixels this mask changed against its base are merged onto
    the current head (``merged``: true, ``based_on`` the base, ``parent_version`` the head);
    only pixels both sides changed to different classes are a 409 ``merge_conflict`` — never a
    lost update. A merged version is not the uploaded mask: GET the labels before building on it."""
    base, scan, shape = _save_target(session, scan_id, if_match, merge)
    schema = scan.project.class_schema
    data = mask.file.read()
    arr, counts = files.decode_mask(data, shape=shape, num_classes=len(schema["classes"]))
    ver = None if verified is None else files.decode_verified(verified.file.read(), shape=shape)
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
        edit=_edit(tool, active_seconds),
        mask_png=files.storable_png(data),
        counts=counts,
        merge=merge,
    )
    return _with_etag(response, row, based_on=base)


@router.patch("", response_model=LabelVersionRead, responses=SAVE_ERRORS)
def save_patch(
    scan_id: PathId,
    response: Response,
    user: ScanMember,
    session: SessionDep,
    storage: StorageDep,
    patch: Annotated[
        UploadFile,
        File(description="PNG (mode L or P) of class ids of the changed region, at most the grid"),
    ],
    row0: Annotated[int, Form(ge=0, le=100_000, description="the patch's top row")],
    col0: Annotated[int, Form(ge=0, le=100_000, description="its left column (wraps past W)")],
    if_match: IfMatch = None,
    verified: Annotated[
        UploadFile | None,
        File(description="PNG of the same region, non-zero = verified; omitted: unchanged"),
    ] = None,
    source: Source = LabelSource.manual,
    message: Message = "",
    tool: Tool = None,
    active_seconds: ActiveSeconds = None,
    merge: Merge = True,
) -> LabelVersionRead:
    """Save a compact change: only the region a stroke touched, written at (row0, col0) over the
    base version named by If-Match. Pixels of the patch equal to the base are no change; the rest
    is saved (and merged onto a newer head) as ``PUT`` would."""
    base, scan, shape = _save_target(session, scan_id, if_match, merge)
    classes = len(scan.project.class_schema["classes"])
    values = files.decode_patch(patch.file.read(), shape=shape, num_classes=classes, what="patch")
    ver = None
    if verified is not None:
        ver = files.decode_patch(
            verified.file.read(), shape=shape, num_classes=None, what="verified patch"
        )
    edited = service.patched(
        session,
        storage,
        scan=scan,
        base_version=base,
        patch=values,
        row0=row0,
        col0=col0,
        verified_patch=None if ver is None else ver > 0,
    )
    row = _save_compact(
        session, storage, scan, base, edited, user=user, source=source, message=message,
        edit=_edit(tool, active_seconds), merge=merge,
    )  # fmt: skip
    return _with_etag(response, row, based_on=base)


@router.patch("/pixels", response_model=LabelVersionRead, responses=SAVE_ERRORS)
def save_pixels(
    scan_id: PathId,
    body: PixelSave,
    response: Response,
    user: ScanMember,
    session: SessionDep,
    storage: StorageDep,
    if_match: IfMatch = None,
) -> LabelVersionRead:
    """Save a compact change as a list of pixels (JSON): ``classes[i]`` (or ``class_id`` for all)
    at (``rows[i]``, ``cols[i]``) over the base version named by If-Match; ``verified`` true or
    false sets those pixels' verified flag. Pixels equal to the base are no change; the rest is
    saved (and merged onto a newer head) as ``PUT`` would."""
    base, scan, _ = _save_target(session, scan_id, if_match, body.merge)
    edited = service.with_pixels(session, storage, scan=scan, base_version=base, body=body)
    row = _save_compact(
        session, storage, scan, base, edited, user=user, source=body.source,
        message=body.message, edit=_edit(body.tool, body.active_seconds), merge=body.merge,
    )  # fmt: skip
    return _with_etag(response, row, based_on=base)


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
    """Every saved version, newest first, with its author's name and the tool and pixels changed
    of its edit (when the save recorded one)."""
    scans_service.get_scan(session, scan_id=scan_id)
    rows = service.history(session, scan_id=scan_id, limit=limit, offset=offset)
    known = service.provenance(session, scan_id=scan_id, versions=[r.version for r in rows])
    out = []
    for r in rows:
        read = LabelVersionRead.model_validate(r)
        p = known[r.version]
        read.author, read.tool, read.pixels_changed = p.author, p.tool, p.pixels_changed
        out.append(read)
    return out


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
        files.etag(row.version, row.mask_sha256),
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
    base = files.parse_if_match(if_match)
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
    base = files.parse_if_match(if_match)
    scan = scans_service.get_scan(session, scan_id=scan_id)
    row = service.accept_pseudo(
        session, storage, scan=scan, base_version=base, request=body, author_id=user.id
    )
    return _with_etag(response, row)
