"""Liveness: the only route besides login that needs no token."""

from __future__ import annotations

import sqlalchemy as sa
from fastapi import APIRouter
from pydantic import BaseModel

from ..db.migrate import current_revision
from ..deps import DatabaseDep

router = APIRouter(tags=["health"])


class Health(BaseModel):
    status: str
    database: str
    revision: str | None


@router.get("/health", response_model=Health)
def health(db: DatabaseDep) -> Health:
    """``ok`` when the database answers; its dialect and migration revision."""
    with db.engine.connect() as conn:
        conn.execute(sa.text("SELECT 1"))
    return Health(
        status="ok", database=db.engine.dialect.name, revision=current_revision(db.engine)
    )
