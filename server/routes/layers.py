"""Layers: any stack, channel, map, ground truth or prediction of a scan as PNG or ``.npy``."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Header, Query, Response

from ..deps import ScanMember, SessionDep, StorageDep
from ..errors import PROBLEM_RESPONSES, Problem, Responses
from ..schemas.ids import MAX_ID
from ..schemas.layers import LayerRead
from ..services import layers as service
from ..services import scans as scans_service
from .caching import file_response, not_modified
from .params import PathId

router = APIRouter(prefix="/scans/{scan_id}/layers", tags=["layers"], responses=PROBLEM_RESPONSES)
NOT_FOUND: Responses = {
    404: {"model": Problem, "description": "unknown scan or layer"},
    409: {"model": Problem, "description": "the scan is not ingested yet"},
}
ModelVersion = Annotated[
    int | None,
    Query(ge=1, le=MAX_ID, description="prediction layers: whose (default active, else newest)"),
]
IfNoneMatch = Annotated[str | None, Header(description="an ETag: 304 if it is still current")]


@router.get("", response_model=list[LayerRead], responses=NOT_FOUND)
def list_layers(
    scan_id: PathId, user: ScanMember, session: SessionDep, storage: StorageDep
) -> list[LayerRead]:
    """Every layer of the scan with its PNG and .npy URLs."""
    scan = scans_service.get_scan(session, scan_id=scan_id)
    return service.list_layers(session, storage, scan=scan)


def _serve(
    scan_id: PathId,
    name: str,
    fmt: str,
    session: SessionDep,
    storage: StorageDep,
    model_version_id: int | None,
    if_none_match: str | None,
) -> Response:
    scan = scans_service.get_scan(session, scan_id=scan_id)
    served = service.layer(
        session, storage, scan=scan, name=name, fmt=fmt, model_version_id=model_version_id
    )
    if not_modified(if_none_match, served.etag):
        return Response(status_code=304, headers={"ETag": served.etag})
    return file_response(served.path, served.media_type, served.etag)


@router.get(
    "/{name}.png",
    response_class=Response,
    responses={
        200: {"content": {"image/png": {}}},
        304: {"description": "not modified"},
        **NOT_FOUND,
    },
)
def layer_png(
    scan_id: PathId,
    name: str,
    user: ScanMember,
    session: SessionDep,
    storage: StorageDep,
    model_version_id: ModelVersion = None,
    if_none_match: IfNoneMatch = None,
) -> Response:
    """A layer rendered as PNG (stacks RGB, channels and maps through a colormap, void black).
    Send the ETag back as If-None-Match to get 304 while it is unchanged."""
    return _serve(scan_id, name, "png", session, storage, model_version_id, if_none_match)


@router.get(
    "/{name}.npy",
    response_class=Response,
    responses={
        200: {"content": {"application/octet-stream": {}}, "description": "NumPy .npy array"},
        304: {"description": "not modified"},
        **NOT_FOUND,
    },
)
def layer_npy(
    scan_id: PathId,
    name: str,
    user: ScanMember,
    session: SessionDep,
    storage: StorageDep,
    model_version_id: ModelVersion = None,
    if_none_match: IfNoneMatch = None,
) -> Response:
    """The raw values as a NumPy ``.npy``: (H, W) for a channel or map, (3k, H, W) for a stack."""
    return _serve(scan_id, name, "npy", session, storage, model_version_id, if_none_match)
