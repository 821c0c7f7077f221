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


def _as_problem(exc: Exception) -> tuple[int, dict[str, Any], dict[str, str] | None]:
    """(status, Problem body, headers) of every error the API answers itself."""
    if isinstance(exc, ApiError):
        return exc.status, exc.body(), {"WWW-Authenticate": "Bearer"} if exc.status == 401 else None
    if isinstance(exc, SphereLabelError):
        status, code = _core_status(exc)
        return status, {"detail": str(exc), "code": code}, None
    if isinstance(exc, DataError):
        # a value the database refused (out of range, too long) that validation let through
        first = str(exc.orig).splitlines()[0] if exc.orig else "invalid value"
        detail = f"the database refused a value: {first}"
        return 422, {"detail": detail, "code": "out_of_range"}, None
    if isinstance(exc, OverflowError):
        # safety net: a number from the request too large to convert (bounds should catch it)
        detail = f"a number in the request is out of range: {exc}"
        return 422, {"detail": detail, "code": "out_of_range"}, None
    if isinstance(exc, StarletteHTTPException):
        code = {404: "not_found", 405: "method_not_allowed", 413: "too_large"}.get(
            exc.status_code, "http_error"
        )
        body = {"detail": str(exc.detail), "code": code}
        return exc.status_code, body, getattr(exc, "headers", None)
    raise TypeError(f"no Problem for {type(exc).__name__}")  # only the kinds installed below


async def _problem_response(request: Request, exc: Exception) -> JSONResponse:
    status, body, headers = _as_problem(exc)
    return JSONResponse(body, status_code=status, headers=headers)


def install_handlers(app: FastAPI) -> None:
    """Answer the API's, the core's and the database's errors as a JSON Problem."""
    for kind in (ApiError, SphereLabelError, DataError, OverflowError, StarletteHTTPException):
        app.add_exception_handler(kind, _problem_response)
