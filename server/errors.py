"""HTTP problems: every error the API sends is JSON ``{"detail": str, "code": str, ...}``.

Services raise ``ApiError`` subclasses (or the core's ``SphereLabelError``); ``install_handlers``
turns them into responses, so routes never build error responses themselves. Request-validation
errors get the same shape (``errors`` lists each field); a database that is busy (SQLite's
"database is locked" after the busy timeout, a PostgreSQL lock or serialization timeout) or away
is 503 with Retry-After, never 500. FastAPI is imported only by ``install_handlers``: the CLI
uses the error classes without paying for it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from pydantic import BaseModel, ConfigDict
from sqlalchemy.exc import DataError, OperationalError
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.requests import Request
from starlette.responses import JSONResponse

if TYPE_CHECKING:
    from fastapi import FastAPI

from contracts.errors import Contended, Gone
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


class ApiError(SphereLabelError):
    """A use case refused the call; a core error too, so a worker records its one line."""

    status = 400
    code = "bad_request"

    def __init__(self, detail: str, **extra: Any) -> None:
        super().__init__(detail)
        self.detail = detail
        self.extra = extra

    def body(self) -> dict[str, Any]:
        return {"detail": self.detail, "code": self.code, **self.extra}

    def headers(self) -> dict[str, str] | None:
        return {"WWW-Authenticate": "Bearer"} if self.status == 401 else None


class NotFound(ApiError, Gone):
    status, code = 404, "not_found"


class Unauthorized(ApiError):
    status, code = 401, "not_authenticated"


class Forbidden(ApiError):
    status, code = 403, "forbidden"


class Conflict(ApiError, Contended):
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


class RetryLater(ApiError):
    """An answer that says when to ask again (``Retry-After``, whole seconds)."""

    def __init__(self, detail: str, *, retry_after_s: float, **extra: Any) -> None:
        self.retry_after = max(1, int(-(-retry_after_s // 1)))  # ceil, at least 1
        super().__init__(detail, retry_after_s=self.retry_after, **extra)

    def headers(self) -> dict[str, str]:
        return {"Retry-After": str(self.retry_after)}


class TooManyRequests(RetryLater):
    status, code = 429, "too_many_requests"


class Busy(RetryLater):
    status, code = 503, "busy"


LOCK_RETRY_S = 2
DOWN_RETRY_S = 10
# PostgreSQL SQLSTATEs of a wait that gave up: lock_not_available, serialization_failure,
# deadlock_detected, query_canceled (statement or lock timeout)
_PG_BUSY = {"55P03", "40001", "40P01", "57014"}


def _database_problem(exc: OperationalError) -> Busy:
    """503 for a database that is busy (locks) or does not answer; the detail names no path."""
    orig = exc.orig
    sqlstate = getattr(orig, "sqlstate", None)
    if "database is locked" in str(orig) or sqlstate in _PG_BUSY:
        return Busy(
            "the database is busy with other writes; try again in a moment",
            retry_after_s=LOCK_RETRY_S,
        )
    problem = Busy("the database does not answer; try again later", retry_after_s=DOWN_RETRY_S)
    problem.code = "database_unavailable"
    return problem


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
    if isinstance(exc, OperationalError):
        exc = _database_problem(exc)
    if isinstance(exc, ApiError):
        return exc.status, exc.body(), exc.headers()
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


async def problem_response(request: Request, exc: Exception) -> JSONResponse:
    status, body, headers = _as_problem(exc)
    return JSONResponse(body, status_code=status, headers=headers)


def validation_problem(errors: list[Any]) -> dict[str, Any]:
    """The Problem body of a request that failed validation: the first error as one line, all of
    them (location, message, type) under ``errors``."""
    listed = [
        {
            "loc": [str(p) for p in e.get("loc", ())],
            "msg": str(e.get("msg", "")),
            "type": str(e.get("type", "")),
        }
        for e in errors[:50]
    ]
    first = listed[0] if listed else {"loc": [], "msg": "invalid request", "type": ""}
    where = ".".join(p for p in first["loc"] if p not in ("body", "query", "path", "header"))
    detail = f"{where}: {first['msg']}" if where else first["msg"]
    return {"detail": f"invalid request: {detail}", "code": "validation_error", "errors": listed}


def install_handlers(app: FastAPI) -> None:
    """Answer the API's, the core's and the database's errors as a JSON Problem."""
    from fastapi.exceptions import RequestValidationError

    from .validation import http_problem_response, validation_response

    for kind in (ApiError, SphereLabelError, DataError, OperationalError, OverflowError):
        app.add_exception_handler(kind, problem_response)
    app.add_exception_handler(StarletteHTTPException, http_problem_response)
    app.add_exception_handler(RequestValidationError, validation_response)
