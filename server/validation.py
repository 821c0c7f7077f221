"""Request-validation errors as Problems, after authentication.

FastAPI parses a JSON or multipart body before it runs an operation's dependencies, so a malformed
body would be answered 422 (400 for multipart) before the token is looked at. These handlers put
the guard first again: on a protected operation a missing or invalid token is 401 and a role too
low 403, whatever the body; only an authorised caller learns what is wrong with the request.
"""

from __future__ import annotations

from fastapi.exceptions import RequestValidationError
from fastapi.routing import APIRoute
from starlette.concurrency import run_in_threadpool
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.requests import Request
from starlette.responses import JSONResponse

from .db import Role
from .deps import project_guard, required_role, user_for_token
from .errors import ApiError, Forbidden, NotFound, problem_response, validation_problem
from .services import members as members_service


def _bearer(request: Request) -> str | None:
    scheme, _, token = request.headers.get("authorization", "").partition(" ")
    return token.strip() or None if scheme.lower() == "bearer" else None


def _authorise(request: Request, route: APIRoute, role: Role) -> None:
    """Unauthorized/Forbidden/NotFound unless the request's token belongs to a user with ``role``
    (on a project-scoped operation: the role in the project the path names, as its guard checks;
    a project named in the body is checked after validation)."""
    db = request.app.state.db
    guard = project_guard(route.dependant)
    with db.session_factory() as session:
        user = user_for_token(session, request.app.state.settings, _bearer(request))
        if guard is not None:
            scope = getattr(guard, "scope", None)
            if scope is not None:
                raw = str(request.path_params.get(f"{scope}_id", ""))
                if not raw.isdigit():
                    raise NotFound(f"{scope} {raw!r} does not exist")
                members_service.require_for(
                    session, user=user, scope=scope, ident=int(raw), role=role
                )
            return
    if not user.role.allows(role):
        raise Forbidden(
            f"this needs the {role.value} role; {user.name!r} is {user.role.value}",
            required_role=role.value,
        )


async def _guard_problem(request: Request) -> JSONResponse | None:
    """The 401/403 a protected operation owes this request, or None (public, or authorised)."""
    route = request.scope.get("route")
    if not isinstance(route, APIRoute) or (role := required_role(route.dependant)) is None:
        return None
    try:
        await run_in_threadpool(_authorise, request, route, Role(role))
    except ApiError as problem:
        headers = problem.headers()
        return JSONResponse(problem.body(), status_code=problem.status, headers=headers)
    return None


async def validation_response(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, RequestValidationError)
    if (guard := await _guard_problem(request)) is not None:
        return guard
    return JSONResponse(validation_problem(list(exc.errors())), status_code=422)


async def http_problem_response(request: Request, exc: Exception) -> JSONResponse:
    """HTTP errors as Problems; a 400 of the body parser (malformed multipart) after the guard."""
    assert isinstance(exc, StarletteHTTPException)
    if exc.status_code == 400 and (guard := await _guard_problem(request)) is not None:
        return guard
    return await problem_response(request, exc)
