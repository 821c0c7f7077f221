"""HTTP problems: every 4xx the API sends is JSON ``{"detail": str, "code": str, ...}``.

Services raise ``ApiError`` subclasses (or the core's ``SphereLabelError``); ``install_handlers``
turns them into responses, so routes never build error responses themselves.
"""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse
from pydantic import BaseModel, ConfigDict
from sqlalchemy.exc import DataError
from starlette.exceptions import HTTPException as StarletteHTTPException

from spherelabel.errors import (
    ConfigError,
    FileTooLargeError,
    LabelError,
    ScanReadError,
    SphereLabelError,
    UnknownFormatError,
)


class Problem(BaseModel):
    """The body of every error response."""

    model_config = ConfigDict(
        extra="allow",
        json_schema_extra={"examples": [{"detail": "scan 42 does not exist", "code": "not_found"}]},
    )
    detail: str
    code: str


class ApiError(Exception):
    status = 400
    code = "bad_request"

    def __init__(self, detail: str, **extra: Any) -> None:
        super().__init__(detail)
        self.detail = detail
        self.extra = extra

    def body(self) -> dict[str, Any]:
        return {"detail": self.detail, "code": self.code, **self.extra}


class NotFound(ApiError):
    status, code = 404, "not_found"


class Unauthorized(ApiError):
    status, code = 401, "not_authenticated"


class Forbidden(ApiError):
    status, code = 403, "forbidden"


class Conflict(ApiError):
    status, code = 409, "conflict"


class StaleVersion(Conflict):
    code = "stale_version"


class PreconditionRequired(ApiError):
    status, code = 428, "precondition_required"


class Invalid(ApiError):
    status, code = 422, "invalid"


class TooLarge(ApiError):
    status, code = 413, "too_large"


class Unsupported(ApiError):
    status, code = 415, "unsupported_format"


def _core_status(exc: SphereLabelError) -> tuple[int, str]:
    if isinstance(exc, FileTooLargeError):
        return 413, "too_large"
    if isinstance(exc, UnknownFormatError):
        return 415, "unsupported_format"
    if isinstance(exc, ScanReadError):
        return 422, "corrupt_file"
    if isinstance(exc, LabelError):
        return 422, "invalid_labels"
    if isinstance(exc, ConfigError):
        return 422, "invalid_config"
    return 422, "invalid"


Responses = dict[int | str, dict[str, Any]]
"""The type of FastAPI's ``responses=`` (extra documented responses of an operation)."""

# Shown on every operation in the OpenAPI (401/403 come with authentication, 404 with ids).
PROBLEM_RESPONSES: Responses = {
    401: {"model": Problem, "description": "missing, expired or revoked token"},
    403: {"model": Problem, "description": "the user's role lacks the right"},
}


def install_handlers(app: FastAPI) -> None:
    @app.exception_handler(ApiError)
    async def _api_error(request: Request, exc: ApiError) -> JSONResponse:
        headers = {"WWW-Authenticate": "Bearer"} if exc.status == 401 else None
        return JSONResponse(exc.body(), status_code=exc.status, headers=headers)

    @app.exception_handler(SphereLabelError)
    async def _core_error(request: Request, exc: SphereLabelError) -> JSONResponse:
        status, code = _core_status(exc)
        return JSONResponse({"detail": str(exc), "code": code}, status_code=status)

    @app.exception_handler(DataError)
    async def _data_error(request: Request, exc: DataError) -> JSONResponse:
        # a value the database refused (out of range, too long) that validation let through
        first = str(exc.orig).splitlines()[0] if exc.orig else "invalid value"
        return JSONResponse(
            {"detail": f"the database refused a value: {first}", "code": "out_of_range"},
            status_code=422,
        )

    @app.exception_handler(OverflowError)
    async def _overflow(request: Request, exc: OverflowError) -> JSONResponse:
        # safety net: a number from the request too large to convert (bounds should catch it)
        return JSONResponse(
            {"detail": f"a number in the request is out of range: {exc}", "code": "out_of_range"},
            status_code=422,
        )

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        code = {404: "not_found", 405: "method_not_allowed", 413: "too_large"}.get(
            exc.status_code, "http_error"
        )
        return JSONResponse(
            {"detail": str(exc.detail), "code": code},
            status_code=exc.status_code,
            headers=getattr(exc, "headers", None),
        )
