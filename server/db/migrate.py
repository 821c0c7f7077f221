"""Alembic, driven from Python: the migrations ship inside the server package.

``upgrade`` first compares the database's revision with the newest migration file's (plain SQL
and a text scan of the versions folder): a database already at head — every CLI call and server
start after the first — skips importing and configuring Alembic, which costs about a second.
"""

from __future__ import annotations

import fcntl
import re
from collections.abc import Iterator
from contextlib import contextmanager
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING

import sqlalchemy as sa
from sqlalchemy.engine import Engine
from sqlalchemy.exc import SQLAlchemyError

if TYPE_CHECKING:
    from alembic.config import Config

# PostgreSQL advisory-lock key, so several server processes starting at once migrate one by one
_PG_LOCK_KEY = 0x5F4E_1A8E


_REVISION = re.compile(r'^revision(?::\s*str)?\s*=\s*["\']([^"\']+)["\']', re.M)
_DOWN = re.compile(r'^down_revision(?::[^=]+)?=\s*["\']([^"\']+)["\']', re.M)


def head_revision() -> str | None:
    """The single head of the shipped migrations, read from their text; None if unclear."""
    revisions, parents = set(), set()
    for file in (resources.files("server") / "migrations" / "versions").iterdir():
        if not file.name.endswith(".py"):
            continue
        text = file.read_text(encoding="utf-8")
        if (rev := _REVISION.search(text)) is None:
            return None
        revisions.add(rev.group(1))
        parents.update(_DOWN.findall(text))
    heads = revisions - parents
    return heads.pop() if len(heads) == 1 else None


def _at_head(engine: Engine) -> bool:
    head = head_revision()
    if head is None:
        return False
    try:
        with engine.connect() as conn:
            rows = conn.execute(sa.text("SELECT version_num FROM alembic_version")).all()
    except SQLAlchemyError:  # no table yet: a new database
        return False
    return [r[0] for r in rows] == [head]


def alembic_config(engine: Engine) -> Config:
    from alembic.config import Config

    ini = resources.files("server") / "alembic.ini"
    cfg = Config(str(ini))
    cfg.set_main_option("script_location", str(resources.files("server") / "migrations"))
    cfg.attributes["engine"] = engine
    return cfg


def upgrade(engine: Engine, revision: str = "head") -> None:
    """Apply migrations up to ``revision`` (idempotent)."""
    if revision == "head" and _at_head(engine):
        return
    from alembic import command

    if engine.dialect.name == "postgresql":
        with engine.connect() as conn:
            conn.exec_driver_sql(f"SELECT pg_advisory_lock({_PG_LOCK_KEY})")
            try:
                command.upgrade(alembic_config(engine), revision)
            finally:
                conn.exec_driver_sql(f"SELECT pg_advisory_unlock({_PG_LOCK_KEY})")
                conn.commit()
        return
    with _file_lock(engine):
        command.upgrade(alembic_config(engine), revision)


@contextmanager
def _file_lock(engine: Engine) -> Iterator[None]:
    """An exclusive lock next to a SQLite file, so processes starting together migrate in turn."""
    database = engine.url.database
    if not database or database == ":memory:":
        yield
        return
    with open(Path(database).with_name(Path(database).name + ".migrate-lock"), "w") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def current_revision(engine: Engine) -> str | None:
    from alembic.runtime.migration import MigrationContext

    with engine.connect() as conn:
        return MigrationContext.configure(conn).get_current_revision()
