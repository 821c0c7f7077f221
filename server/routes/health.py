"""Health: the only route besides login that needs no token. The database and the job queue are
checked separately; 200 only when both answer, else 503 naming the one that does not."""

from __future__ import annotations

import sqlalchemy as sa
from fastapi import APIRouter
from fastapi.responses import JSONResponse
from pydantic import BaseModel, Field
from sqlalchemy.exc import SQLAlchemyError

from contracts.queue import queue_problem

from ..db.migrate import current_revision
from ..deps import DatabaseDep, SettingsDep

router = APIRouter(tags=["health"])


class Check(BaseModel):
    ok: bool
    detail: str = Field("", description="why it does not answer (empty when it does)")


class Health(BaseModel):
    status: str = Field(description="ok, or unavailable when a check failed")
    database: str = Field(description="the database's dialect")
    revision: str | None = Field(description="its migration revision (None if unreachable)")
    queue: str = Field(description="the job queue's backend: sqlite or redis")
    checks: dict[str, Check] = Field(description="database and queue, each ok or not")
    failed: list[str] = Field(default_factory=list, description="the checks that failed")


def _database_check(db: DatabaseDep) -> tuple[Check, str | None]:
    try:
        with db.engine.connect() as conn:
            conn.execute(sa.text("SELECT 1"))
        return Check(ok=True), current_revision(db.engine)
    except SQLAlchemyError as exc:
        first = str(getattr(exc, "orig", None) or exc).strip().splitlines()
        return Check(ok=False, detail=f"{type(exc).__name__}: {first[0] if first else ''}"), None


@router.get(
    "/health",
    response_model=Health,
    responses={503: {"model": Health, "description": "the database or the queue does not answer"}},
)
def health(db: DatabaseDep, settings: SettingsDep) -> Health | JSONResponse:
    """``ok`` when the database and the job queue both answer; the database's dialect and
    migration revision, and each check."""
    database, revision = _database_check(db)
    problem = queue_problem(settings.huey_url)
    queue = Check(ok=problem is None, detail=problem or "")
    checks = {"database": database, "queue": queue}
    failed = [name for name, check in checks.items() if not check.ok]
    body = Health(
        status="unavailable" if failed else "ok",
        database=db.engine.dialect.name,
        revision=revision,
        queue="sqlite" if settings.huey_url.startswith("sqlite") else "redis",
        checks=checks,
        failed=failed,
    )
    if failed:
        return JSONResponse(body.model_dump(mode="json"), status_code=503)
    return body
