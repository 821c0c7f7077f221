"""Scans: streamed upload, registration from the import folder, list with progress, the scanner
position (PATCH, ingests again), delete."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Header, Query, Request, Response, status
from starlette.concurrency import run_in_threadpool

from ..db import ScanStatus
from ..deps import (
    CuratorUser,
    DatabaseDep,
    ProjectCurator,
    ProjectMember,
    ScanCurator,
    ScanMember,
    SessionDep,
    SettingsDep,
    StorageDep,
)
from ..errors import PROBLEM_RESPONSES, Problem, Responses, TooLarge
from ..schemas.ids import MAX_ID
from ..schemas.scans import ImportFile, ScanDetail, ScanImport, ScanName, ScanRead, ScanUpdate
from ..services import layers as layers_service
from ..services import projects as projects_service
from ..services import scans as service
from .caching import file_response, not_modified
from .params import PathId

router = APIRouter(tags=["scans"], responses=PROBLEM_RESPONSES)
NOT_FOUND: Responses = {404: {"model": Problem, "description": "unknown project or scan"}}
BAD_FILE: Responses = {
    409: {"model": Problem, "description": "a scan of that name exists in the project"},
    413: {"model": Problem, "description": "larger than SPHERELABEL_MAX_UPLOAD_BYTES"},
    415: {"model": Problem, "description": "format not recognised"},
    422: {
        "model": Problem,
        "description": "corrupt, truncated or empty file, bad file name or scanner position",
    },
}
OCTET_BODY: dict[str, Any] = {
    "requestBody": {
        "required": True,
        "description": "the scan file's bytes, stored byte-identical",
        "content": {"application/octet-stream": {"schema": {"type": "string", "format": "binary"}}},
    }
}


@router.post(
    "/projects/{project_id}/scans",
    response_model=list[ScanRead],
    status_code=status.HTTP_201_CREATED,
    responses={**NOT_FOUND, **BAD_FILE},
    openapi_extra=OCTET_BODY,
)
async def upload_scan(
    project_id: PathId,
    request: Request,
    user: ProjectCurator,
    db: DatabaseDep,
    storage: StorageDep,
    settings: SettingsDep,
    filename: Annotated[
        str,
        Query(
            min_length=1,
            max_length=255,
            description="original file name; its suffix gives the format",
        ),
    ],
    name: Annotated[ScanName | None, Query(description="scan name (default: file stem)")] = None,
    import_labels: Annotated[
        bool,
        Query(description="the file's labels become label version 1; false: ground truth only"),
    ] = True,
    scanner_position: Annotated[
        str | None,
        Query(
            max_length=200,
            description="x,y,z: the scanner position in the file's coordinates (files of one "
            "scan); default: the file's pose, else estimated from the points",
            examples=["512301.5,5403020.25,311.8"],
        ),
    ] = None,
) -> list[ScanRead]:
    """Upload a scan file as the raw request body (streamed to disk, size-limited).

    The file's headers are checked (bounded memory); each scan it holds becomes a scan row with
    a queued ``ingest`` job (full read, scanner pose, projection, features, maps). Nothing is
    stored for a refused file; a fault only the full read finds fails the scan with its reason.
    """
    declared = request.headers.get("content-length")
    service.check_upload_size(int(declared) if declared and declared.isdigit() else None, settings)
    position = service.parse_position(scanner_position)

    def project_exists() -> None:
        with db.session_factory() as session:
            projects_service.get_project(session, project_id=project_id)

    await run_in_threadpool(project_exists)  # 404 before reading any of the body
    writer = storage.writer(limit=settings.max_upload_bytes)
    try:
        async for chunk in request.stream():
            try:
                writer.write(chunk)
            except OverflowError:
                raise TooLarge(
                    f"the upload passed the limit of {settings.max_upload_bytes:,} bytes",
                    limit=settings.max_upload_bytes,
                ) from None

        def register() -> list[ScanRead]:
            with db.session_factory() as session:
                scans = service.register_file(
                    session,
                    storage,
                    settings,
                    project_id=project_id,
                    writer=writer,
                    filename=filename,
                    name=name,
                    user=user,
                    import_labels=import_labels,
                    scanner_position=position,
                )
                return service.to_reads(session, scans)

        return await run_in_threadpool(register)
    finally:
        writer.discard()


@router.post(
    "/projects/{project_id}/scans/import",
    response_model=list[ScanRead],
    status_code=status.HTTP_201_CREATED,
    responses={**NOT_FOUND, **BAD_FILE},
)
def import_scan(
    project_id: PathId,
    body: ScanImport,
    user: ProjectCurator,
    session: SessionDep,
    storage: StorageDep,
    settings: SettingsDep,
) -> list[ScanRead]:
    """Register a file of the server's import folder (SPHERELABEL_IMPORT_DIR); no other path."""
    scans = service.register_import(
        session,
        storage,
        settings,
        project_id=project_id,
        relative=body.path,
        name=body.name,
        user=user,
        import_labels=body.import_labels,
        scanner_position=body.scanner_position,
    )
    return service.to_reads(session, scans)


@router.get("/imports", response_model=list[ImportFile], responses={422: {"model": Problem}})
def list_import_files(user: CuratorUser, settings: SettingsDep) -> list[ImportFile]:
    """Scan files in the import folder that ``POST …/scans/import`` accepts."""
    return service.list_import_files(settings)


@router.get("/projects/{project_id}/scans", response_model=list[ScanRead], responses=NOT_FOUND)
def list_scans(
    project_id: PathId,
    user: ProjectMember,
    session: SessionDep,
    status: ScanStatus | None = None,
    source_sha256: Annotated[
        str | None,
        Query(
            pattern="^[0-9a-f]{64}$",
            description="only scans stored from a file with this content (lower-case hex "
            "SHA-256): a client asks whether the project holds a file before sending it",
        ),
    ] = None,
    limit: Annotated[int, Query(ge=1, le=1000)] = 500,
    offset: Annotated[int, Query(ge=0, le=MAX_ID)] = 0,
) -> list[ScanRead]:
    """The project's scans with their progress: labelled %, verified %, mean uncertainty."""
    scans = service.list_scans(
        session,
        project_id=project_id,
        status=status,
        source_sha256=source_sha256,
        limit=limit,
        offset=offset,
    )
    return service.to_reads(session, scans)


@router.get("/scans/{scan_id}", response_model=ScanDetail, responses=NOT_FOUND)
def get_scan(scan_id: PathId, user: ScanMember, session: SessionDep) -> ScanDetail:
    return service.to_detail(session, service.get_scan(session, scan_id=scan_id))


@router.patch(
    "/scans/{scan_id}",
    response_model=ScanDetail,
    responses={
        **NOT_FOUND,
        409: {"model": Problem, "description": "being ingested, or has label versions"},
    },
)
def update_scan(
    scan_id: PathId,
    body: ScanUpdate,
    user: ScanCurator,
    session: SessionDep,
    settings: SettingsDep,
) -> ScanDetail:
    """Give the scan its scanner position (curators): stored, and the scan is ingested again
    (a new ingest job; the scan is ``queued``). The fix for a scan that failed with "not a
    single-position scan", or whose estimated pose is off."""
    scan = service.set_scanner_position(
        session, settings, scan_id=scan_id, position=body.scanner_position, user=user
    )
    return service.to_detail(session, scan)


@router.delete("/scans/{scan_id}", status_code=status.HTTP_204_NO_CONTENT, responses=NOT_FOUND)
def delete_scan(scan_id: PathId, user: ScanCurator, session: SessionDep) -> None:
    """Delete a scan with its label versions, artefacts, predictions and jobs."""
    service.delete_scan(session, scan_id=scan_id)


@router.get(
    "/scans/{scan_id}/thumbnail.png",
    response_class=Response,
    responses={
        200: {"content": {"image/png": {}}},
        304: {"description": "not modified"},
        **NOT_FOUND,
    },
)
def thumbnail(
    scan_id: PathId,
    user: ScanMember,
    session: SessionDep,
    storage: StorageDep,
    width: Annotated[int, Query(ge=16, le=1024)] = 256,
    if_none_match: Annotated[str | None, Header(description="304 if still current")] = None,
) -> Response:
    """A small picture of the scan (its first stack, downscaled) for lists of scans."""
    scan = service.get_scan(session, scan_id=scan_id)
    served = layers_service.thumbnail(session, storage, scan=scan, width=width)
    if not_modified(if_none_match, served.etag):
        return Response(status_code=304, headers={"ETag": served.etag})
    return file_response(served.path, served.media_type, served.etag)
