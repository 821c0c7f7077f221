"""Request-validation errors as Problems, after authentication.

FastAPI parses a JSON or multipart body before it runs an operation's dependencies, so a malformed
body would be answered 422 before the token is looked at. ``validation_response`` puts the guard
first again: on a protected operation a missing or invalid token is 401 and a role too low 403,
whatever the body; only an authorised caller learns what is wrong with the request.
"""

from __future__ import annotations

from fastapi.exceptions import RequestValidationError
from fastapi.routing import APIRoute
from starlette.concurrency import run_in_threadpool
from starlette.requests import Request
from starlette.responses import JSONResponse

from .db import Role
from .deps import required_role, user_for_token
from .errors import ApiError, Forbidden, validation_problem


def _bearer(request: Request) -> str | None:
    scheme, _, token = request.headers.get("authorization", "").partition(" ")
    return token.strip() or None if scheme.lower() == "bearer" else None


def _authorise(request: Request, role: Role) -> None:
    """Unauthorized/Forbidden unless the request's token belongs to a user with ``role``."""
    db = request.app.state.db
    with db.session_factory() as session:
        user = user_for_token(session, request.app.state.settings, _bearer(request))
    if not user.role.allows(role):
        raise Forbidden(
            f"this needs the {role.value} role; {user.name!r} is {user.role.value}",
            required_role=role.value,
        )


async def validation_response(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, RequestValidationError)
    route = request.scope.get("route")
    role = required_role(route.dependant) if isinstance(route, APIRoute) else None
    if role is not None:
        try:
            await run_in_threadpool(_authorise, request, Role(role))
        except ApiError as problem:
            return JSONResponse(
                problem.body(), status_code=problem.status, headers=problem.headers()
            )
    return JSONResponse(validation_problem(list(exc.errors())), status_code=422)
