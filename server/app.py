"""The FastAPI application factory: ``create_app(settings)``; uvicorn runs it with ``--factory``.

Everything stateful (engine, storage) is built here or in the lifespan from the injected Settings,
never at import. Routers are mounted under ``/api/v1``; the static frontend, when present, at ``/``.
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path

from fastapi import APIRouter, FastAPI
from fastapi.middleware.cors import CORSMiddleware
from fastapi.routing import APIRoute
from fastapi.staticfiles import StaticFiles
from starlette.types import Scope

from . import api_doc
from .db.migrate import upgrade
from .db.session import Database
from .deps import API_PREFIX, project_guard, required_role
from .errors import install_handlers
from .limits import BodyLimit
from .login_guard import LoginGuard
from .options import Options
from .routes import (
    auth,
    events,
    export,
    focus,
    health,
    jobs,
    labels,
    layers,
    members,
    models,
    presence,
    projects,
    review,
    scans,
    users,
)
from .routes.caching import set_memory_budget
from .security_headers import SecurityHeaders
from .settings import Settings, get_settings
from .storage import Storage

ROUTERS = [
    health.router,
    auth.router,
    users.router,
    projects.router,
    members.router,
    scans.router,
    labels.router,
    events.router,
    presence.router,
    layers.router,
    review.router,
    jobs.router,
    models.router,
    export.router,
    focus.router,
]

DESCRIPTION = """
REST API of SphereLabel: projects, scans, feature layers, label versions, the uncertainty review
queue, jobs, model versions and exports. Authenticate with `POST /api/v1/auth/login` (form fields
`username`, `password`) and send `Authorization: Bearer <token>`; long-lived tokens for batch
use come from `POST /api/v1/auth/tokens`. Every operation lists the role it needs
(`x-required-role`): annotator < curator < admin; for `x-project-scoped` operations it is the role
in the project (members only: others get 404, admins pass). Errors are JSON
`{"detail": ..., "code": ...}`.
"""


def _document_roles(router: APIRouter) -> None:
    for route in router.routes:
        if isinstance(route, APIRoute):
            role = required_role(route.dependant)
            if role and "x-required-role" not in (route.openapi_extra or {}):  # once per process
                scoped = project_guard(route.dependant) is not None
                extra = {"x-required-role": role, **({"x-project-scoped": True} if scoped else {})}
                where = " in the project (admins: every project; non-members get 404)"
                route.openapi_extra = {**(route.openapi_extra or {}), **extra}
                route.description = (
                    f"{route.description}\n\nRequires role **{role}**{where if scoped else ''}."
                ).strip()


class FrontendFiles(StaticFiles):
    """The browser app's files only: not node_modules, package.json or notes next to them."""

    SERVED = ("index.html", "css/", "js/", "vendor/", "img/", "favicon")

    def get_path(self, scope: Scope) -> str:
        path = super().get_path(scope)
        if path in ("", ".") or path.startswith(self.SERVED):
            return path
        return "__not_served__"  # resolves to nothing: 404


def _frontend_dir(settings: Settings) -> Path | None:
    folder = settings.frontend_dir or Path(__file__).resolve().parents[1] / "frontend"
    return folder if (folder / "index.html").is_file() else None


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or get_settings()
    settings.data_dir.mkdir(parents=True, exist_ok=True)
    db = Database.from_settings(settings)

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        if settings.migrate_on_start:
            upgrade(db.engine)
        yield
        db.dispose()

    app = FastAPI(
        title="SphereLabel API",
        version="0.1.0",
        description=DESCRIPTION,
        lifespan=lifespan,
        openapi_url="/openapi.json",
        docs_url="/docs",
        redoc_url=None,
    )
    app.state.settings = settings
    app.state.db = db
    app.state.storage = Storage(settings.data_dir)
    app.state.login_guard = LoginGuard.from_settings(settings)
    set_memory_budget(settings.file_cache_mb * 2**20)
    install_handlers(app)
    app.add_middleware(
        BodyLimit,
        default_bytes=settings.max_request_bytes,
        upload_bytes=settings.max_upload_bytes,
    )
    app.add_middleware(Options, spec=lambda: app.openapi())
    app.add_middleware(SecurityHeaders)  # outside the body limit: also on its 413s
    if settings.cors_origins:
        app.add_middleware(
            CORSMiddleware,
            allow_origins=settings.cors_origins,
            allow_methods=["*"],
            allow_headers=["*"],
            expose_headers=["ETag", "X-Label-Version", "X-Total-Count"],
        )
    for router in ROUTERS:
        _document_roles(router)
        app.include_router(router, prefix=API_PREFIX)
    api_doc.install(app)
    frontend = _frontend_dir(settings)
    if frontend is not None:
        app.mount("/", FrontendFiles(directory=frontend, html=True), name="frontend")
    return app
