"""Exports: a scan's mask (PNG named after the scan) and a project's dataset archive (zip).
Labelled point clouds (PLY/LAS) are queued as ``export`` jobs (``POST /jobs``)."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Annotated

from fastapi import APIRouter, Query, Response
from fastapi.responses import FileResponse
from starlette.background import BackgroundTask

from ..deps import ProjectCurator, ScanMember, SessionDep, StorageDep
from ..errors import PROBLEM_RESPONSES, Problem, Responses
from ..schemas.ids import MAX_ID
from ..services import export as service
from ..services import projects as projects_service
from ..services import scans as scans_service
from .caching import file_response
from .params import PathId

router = APIRouter(tags=["export"], responses=PROBLEM_RESPONSES)
NOT_FOUND: Responses = {404: {"model": Problem, "description": "unknown scan, project or version"}}


@router.get(
    "/scans/{scan_id}/export/mask.png",
    response_class=Response,
    responses={200: {"content": {"image/png": {}}}, **NOT_FOUND},
)
def export_mask(
    scan_id: PathId,
    user: ScanMember,
    session: SessionDep,
    storage: StorageDep,
    version: Annotated[
        int | None, Query(ge=1, le=MAX_ID, description="default: the current version")
    ] = None,
) -> Response:
    """The mask as a PNG download named ``<scan name>.png`` (uint8 class ids, 255 unlabelled)."""
    scan = scans_service.get_scan(session, scan_id=scan_id)
    path, tag, name = service.mask_file(session, storage, scan=scan, version=version)
    return file_response(path, "image/png", tag, filename=name)


@router.get(
    "/projects/{project_id}/export/dataset.zip",
    response_class=FileResponse,
    responses={200: {"content": {"application/zip": {}}}, **NOT_FOUND},
)
def export_dataset(
    project_id: PathId, user: ProjectCurator, session: SessionDep, storage: StorageDep
) -> FileResponse:
    """Every scan's current mask and verified mask, with project.json and scans.json."""
    project = projects_service.get_project(session, project_id=project_id)
    fd, name = tempfile.mkstemp(dir=storage.tmp_dir, prefix="export-", suffix=".zip")
    os.close(fd)
    try:
        path = service.dataset_archive(session, storage, project=project, target=Path(name))
    except BaseException:
        os.unlink(name)
        raise
    return FileResponse(
        path,
        media_type="application/zip",
        filename=f"{service.safe_name(project.name)}.zip",
        background=BackgroundTask(os.unlink, name),
    )
